"""ArUco dictionaries (predefined by name or custom OpenCV YAML files) and marker images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import ConfigError

DEFAULT_DICTIONARY = "DICT_4X4_50"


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
        if not 0 <= marker_id < self.size:
            raise ConfigError(
                f"{role} id {marker_id} is not in {self.spec} (it has ids 0..{self.size - 1})"
            )

    def image(self, marker_id: int, side_px: int, border_bits: int = 1) -> np.ndarray:
        """The marker as a uint8 image of ``side_px`` pixels (black border included)."""
        self.check_id(marker_id)
        return cv2.aruco.generateImageMarker(self.dictionary, marker_id, side_px, borderBits=border_bits)


def load_dictionary(spec: str) -> MarkerDictionary:
    """A predefined dictionary by name (``DICT_4X4_50``, case-insensitive, ``DICT_`` optional) or a custom
    dictionary file in OpenCV's YAML format (``nmarkers``, ``markersize``, ``marker_0`` ...)."""
    text = str(spec).strip()
    path = Path(text)
    if path.suffix.lower() in (".yml", ".yaml", ".json", ".xml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"dictionary file {path} does not exist")
        d = cv2.aruco.Dictionary()
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
            ok = fs.isOpened() and d.readDictionary(fs.root())
            fs.release()
        except (cv2.error, SystemError):
            ok = False
        if not ok or d.bytesList is None or d.bytesList.shape[0] == 0:
            raise ConfigError(
                f"{path} is not an OpenCV dictionary file (expected nmarkers, markersize, marker_0 ...)"
            )
        return MarkerDictionary(str(path), d)
    name = text.upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    names = predefined_names()
    if name not in names:
        raise ConfigError(
            f"unknown dictionary {spec!r}: use a dictionary file or one of {', '.join(names)}"
        )
    return MarkerDictionary(name, cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)))
