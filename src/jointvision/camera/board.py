"""The calibration board: its specification with the defaults in one place, the OpenCV board it describes,
and its file (``board.toml``, lengths in mm) that 'jointvision board' writes and 'calibrate --board' reads."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError
from ..files import Fields, read_toml, write_text_atomic

if TYPE_CHECKING:
    import cv2

BOARD_KINDS = ("charuco", "chessboard")
MAX_SQUARES = 200


@dataclass(frozen=True)
class BoardSpec:
    """A calibration target. ``kind`` 'charuco': squares_x by squares_y squares of square_mm with markers of
    marker_mm; 'chessboard': squares_x by squares_y INNER corners (OpenCV's pattern size), square_mm.

    The defaults are the package's board: 11 x 8 squares of 15.6 mm with 11.7 mm markers of DICT_6X6_250."""

    kind: str = "charuco"
    squares_x: int = 11
    squares_y: int = 8
    square_mm: float = 15.6
    marker_mm: float = 11.7
    dictionary: str = "DICT_6X6_250"
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.kind not in BOARD_KINDS:
            raise ConfigError(f"board kind must be 'charuco' or 'chessboard', got {self.kind!r}")
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= MAX_SQUARES:
                raise ConfigError(f"{name} must be a whole number in 2..{MAX_SQUARES}, got {v!r}")
        if not (isinstance(self.square_mm, int | float) and 0.1 <= self.square_mm <= 2000):
            raise ConfigError(f"square size must be 0.1-2000 mm, got {self.square_mm!r} mm")
        if self.kind == "charuco" and not (
            isinstance(self.marker_mm, int | float) and 0.1 * self.square_mm <= self.marker_mm < self.square_mm
        ):
            raise ConfigError(
                f"marker size must be smaller than the square and at least a tenth of it ({self.marker_mm} mm vs "
                f"{self.square_mm} mm)"
            )

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board (lengths in mm); ConfigError when the dictionary has too few markers."""
        import cv2  # OpenCV only where a board is built: the command line reads the spec's defaults without it

        from ..markers.dictionary import load_dictionary

        d = load_dictionary(self.dictionary)
        need = (self.squares_x * self.squares_y) // 2
        if need > d.size:
            raise ConfigError(f"a {self.squares_x}x{self.squares_y} board needs {need} markers; {d.spec} has {d.size}")
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), float(self.square_mm), float(self.marker_mm),
                                   d.dictionary)
        b.setLegacyPattern(self.legacy)
        return b

    @property
    def corner_count(self) -> int:
        if self.kind == "chessboard":
            return self.squares_x * self.squares_y
        return (self.squares_x - 1) * (self.squares_y - 1)

    def describe(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard {self.squares_x}x{self.squares_y} inner corners, {self.square_mm:g} mm squares"
        return (
            f"ChArUco {self.squares_x}x{self.squares_y} squares of {self.square_mm:g} mm, markers "
            f"{self.marker_mm:g} mm, {self.dictionary}{', legacy pattern' if self.legacy else ''}"
        )


def board_y_down(board: cv2.aruco.CharucoBoard) -> bool:
    """Whether the board's object-point y axis points down in ``board.generateImage`` (True for OpenCV >= 4.6).

    Found by drawing the board and comparing which squares are solid black with the squares that, by their object
    points, hold a marker (read with y down, and with y up)."""
    import numpy as np

    nx, ny = board.getChessboardSize()
    sq = float(board.getSquareLength())
    cells = int(board.getDictionary().markerSize) + 2
    px = max(40, int(np.ceil(2 * cells * sq / float(board.getMarkerLength()))))  # markers get >= 2 px per cell
    img = board.generateImage((nx * px, ny * px), marginSize=0, borderBits=1)
    solid = img.reshape(ny, px, nx, px).max(axis=(1, 3)) == 0
    holds = np.zeros((ny, nx), bool)
    for corners in board.getObjPoints():
        cx, cy = np.asarray(corners, float).reshape(-1, 3)[:, :2].mean(axis=0)
        holds[int(cy // sq), int(cx // sq)] = True
    if np.array_equal(solid, ~holds):
        return True
    if np.array_equal(solid, ~holds[::-1]):
        return False
    raise RuntimeError("cannot relate the board's object points to the image OpenCV draws")


def save_board_spec(spec: BoardSpec, path: str | Path) -> None:
    import tomli_w  # loaded where a board file is written (the command line reads this module's defaults)

    write_text_atomic(path, "# jointvision calibration board (lengths in mm)\n" + tomli_w.dumps(asdict(spec)))


def load_board_spec(path: str | Path) -> BoardSpec:
    """Read a board file; every field is checked (ConfigError naming the file and the field)."""
    f = Fields(read_toml(path, "board file", " (write one with 'jointvision board')"), path)
    unknown = sorted(set(f.data) - set(BoardSpec.__dataclass_fields__))
    if unknown:
        raise ConfigError(f"{path}: unknown field(s) {', '.join(unknown)} (a board file has "
                          f"{', '.join(BoardSpec.__dataclass_fields__)})")
    d = BoardSpec()
    spec = {
        "kind": f.string("kind", d.kind, choices=BOARD_KINDS),
        "squares_x": f.integer("squares_x", d.squares_x, lo=2, hi=MAX_SQUARES),
        "squares_y": f.integer("squares_y", d.squares_y, lo=2, hi=MAX_SQUARES),
        "square_mm": f.number("square_mm", d.square_mm, lo=0.1, hi=2000),
        "marker_mm": f.number("marker_mm", d.marker_mm, lo=0.0, lo_open=True, hi=2000),
        "dictionary": f.string("dictionary", d.dictionary),
        "legacy": f.boolean("legacy", d.legacy),
    }
    try:
        return BoardSpec(**spec)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
