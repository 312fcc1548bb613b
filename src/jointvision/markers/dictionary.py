"""ArUco dictionaries (predefined by name or custom OpenCV YAML files) and marker images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError


def predefined_names() -> list[str]:
    """Names of OpenCV's predefined dictionaries, e.g. ``DICT_4X4_50``."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)


@dataclass(frozen=True)
class MarkerDictionary:
    """A dictionary together with the name or file it came from (kept for joint files and messages)."""

    spec: str
    dictionary: cv2.aruco.Dictionary

    @property
    def size(self) -> int:
        return int(self.dictionary.bytesList.shape[0])

    @property
    def bits(self) -> int:
        return int(self.dictionary.markerSize)

    def check_id(self, marker_id: int, role: str = "marker") -> None:
        if isinstance(marker_id, bool) or not isinstance(marker_id, int | np.integer) or not 0 <= marker_id < self.size:
            raise ConfigError(
                f"{role} id {marker_id} is not in {self.spec} (it has ids 0..{self.size - 1})"
            )

    def image(self, marker_id: int, side_px: int, border_bits: int = 1) -> np.ndarray:
        """The marker as a uint8 image of ``side_px`` pixels (black border included)."""
        self.check_id(marker_id)
        return cv2.aruco.generateImageMarker(self.dictionary, marker_id, side_px, borderBits=border_bits)


#: limits of a dictionary file: marker bits per side and number of markers
MAX_MARKER_BITS = 12
MAX_MARKERS = 100_000


def _read_dictionary_file(path: Path) -> cv2.aruco.Dictionary:
    """A custom dictionary in OpenCV's format; every field is checked before OpenCV reads it (a wrong
    ``markersize`` would otherwise make it allocate without bound)."""
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):
        fs = None
    if fs is None or not fs.isOpened():
        raise ConfigError(f"{path} is not an OpenCV dictionary file (expected nmarkers, markersize, marker_0 ...)")
    try:
        fields = {}
        for name, hi in (("nmarkers", MAX_MARKERS), ("markersize", MAX_MARKER_BITS)):
            node = fs.getNode(name)
            if node.empty() or not node.isInt():
                raise ConfigError(f"{path}: field '{name}' must be a whole number")
            v = int(node.real())
            if not 1 <= v <= hi:
                raise ConfigError(f"{path}: field '{name}' must be in 1..{hi}, got {v}")
            fields[name] = v
        n, bits = fields["nmarkers"], fields["markersize"]
        for i in range(n):
            node = fs.getNode(f"marker_{i}")
            text = node.string() if not node.empty() and node.isString() else None
            if text is None or len(text) != bits * bits or set(text) - {"0", "1"}:
                raise ConfigError(f"{path}: field 'marker_{i}' must be a string of {bits * bits} 0s and 1s")
        d = cv2.aruco.Dictionary()
        ok = d.readDictionary(fs.root())
    except (cv2.error, SystemError):
        ok = False
    finally:
        fs.release()
    if not ok or d.bytesList is None or d.bytesList.shape[0] == 0:
        raise ConfigError(f"{path} is not an OpenCV dictionary file (expected nmarkers, markersize, marker_0 ...)")
    return d


def load_dictionary(spec: str) -> MarkerDictionary:
    """A predefined dictionary by name (``DICT_4X4_50``, case-insensitive, ``DICT_`` optional) or a custom
    dictionary file in OpenCV's YAML format (``nmarkers``, ``markersize``, ``marker_0`` ...)."""
    text = str(spec).strip()
    path = Path(text)
    if path.suffix.lower() in (".yml", ".yaml", ".json", ".xml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"dictionary file {path} does not exist")
        return MarkerDictionary(str(path), _read_dictionary_file(path))
    name = text.upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    names = predefined_names()
    if name not in names:
        raise ConfigError(
            f"unknown dictionary {spec!r}: use a dictionary file or one of {', '.join(names)}"
        )
    return MarkerDictionary(name, cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)))
