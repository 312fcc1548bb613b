"""Camera files: OpenCV FileStorage (YAML, XML or JSON, as OpenCV's calibration tools write them) and ROS
camera_info YAML. The format is detected from the content; every field is checked."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ..errors import ConfigError
from ..files import Fields, atomic_write, shown
from .model import CameraModel

#: file suffixes OpenCV's FileStorage writes (and this module reads)
CAMERA_SUFFIXES = (".yaml", ".yml", ".xml", ".json")
#: ROS distortion models with OpenCV's pinhole distortion
ROS_PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")


def _node_int(fs: cv2.FileStorage, name: str, path: Path) -> int | None:
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        return None
    if not node.isInt():
        raise ConfigError(f"{path}: field '{name}' must be a whole number of pixels")
    return int(node.real())


def _node_matrix(fs: cv2.FileStorage, name: str, path: Path) -> np.ndarray | None:
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        return None
    mat = node.mat()
    if mat is None:
        raise ConfigError(f"{path}: field '{name}' must be an OpenCV matrix (!!opencv-matrix)")
    return np.asarray(mat, dtype=np.float64)


def _read_filestorage(path: Path) -> CameraModel:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_AUTO)
    except (cv2.error, SystemError):
        raise ConfigError(f"{path}: malformed OpenCV camera file") from None
    try:
        if not fs.isOpened():
            raise ConfigError(f"{path}: not a readable OpenCV camera file")
        K = _node_matrix(fs, "camera_matrix", path)
        if K is None:
            raise ConfigError(f"{path}: field 'camera_matrix' is missing")
        if K.shape != (3, 3):
            raise ConfigError(f"{path}: field 'camera_matrix' must be 3x3, got {K.shape[0]}x{K.shape[1]}")
        dist = _node_matrix(fs, "distortion_coefficients", path)
        w, h = _node_int(fs, "image_width", path), _node_int(fs, "image_height", path)
    except (cv2.error, SystemError):
        raise ConfigError(f"{path}: malformed OpenCV camera file") from None
    finally:
        fs.release()
    if (w is None) != (h is None):
        raise ConfigError(f"{path}: give both image_width and image_height, or neither")
    for name, v in (("image_width", w), ("image_height", h)):
        if v is not None and not 1 <= v <= 100_000:
            raise ConfigError(f"{path}: field '{name}' must be 1-100000 px, got {v} (leave both out when the "
                              "size is not known)")
    # without image_width/image_height the camera is taken to be used at its calibrated resolution
    try:
        return CameraModel(K, np.zeros(5) if dist is None else dist.reshape(-1), w or 0, h or 0)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _ros_numbers(f: Fields, key: str, n: int | None) -> np.ndarray:
    """The ``data`` list of a ROS matrix field (``n`` numbers when given)."""
    table = f.table(key, required=True)
    data = table.data.get("data")
    if not isinstance(data, list) or (n is not None and len(data) != n):
        raise ConfigError(f"{table.name('data')} must be a list of {n or 'the'} numbers, got {shown(data)}")
    return np.array(table.numbers("data", len(data)))


def _read_ros(data: dict[str, Any], path: Path) -> CameraModel:
    f = Fields(data, path)
    model = f.string("distortion_model", "plumb_bob")
    if model not in ROS_PINHOLE_MODELS:
        raise ConfigError(
            f"{path}: distortion_model '{model}' is not supported (only {', '.join(ROS_PINHOLE_MODELS)}: the "
            "pinhole model with OpenCV's distortion); calibrate the camera with it"
        )
    K = _ros_numbers(f, "camera_matrix", 9).reshape(3, 3)
    dist = _ros_numbers(f, "distortion_coefficients", None) if f.has("distortion_coefficients") else np.zeros(5)
    w = f.integer("image_width", lo=1, hi=100_000)
    h = f.integer("image_height", lo=1, hi=100_000)
    try:
        return CameraModel(K, dist, w, h)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_camera(path: str | Path) -> CameraModel:
    """Read a camera file, detecting OpenCV FileStorage (YAML, XML, JSON) or ROS camera_info YAML."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"camera file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(f"camera file {path} cannot be read: {exc.strerror}") from None
    head = text.lstrip()
    if head.startswith(("%YAML", "<?xml", "<opencv_storage")) or "!!opencv-matrix" in text or (
        head.startswith("{") and '"camera_matrix"' in text
    ):
        return _read_filestorage(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise ConfigError(f"{path}: lists or mappings nested too deeply to be a camera file") from None
    if isinstance(data, dict) and "camera_matrix" in data:
        return _read_ros(data, path)
    raise ConfigError(
        f"{path}: not a camera file (expected OpenCV YAML/XML/JSON with camera_matrix, or ROS camera_info YAML)"
    )


def check_camera_path(path: str | Path) -> Path:
    """A camera file to write must have a suffix OpenCV's FileStorage writes and ``load_camera`` reads."""
    p = Path(path)
    if p.suffix.lower() not in CAMERA_SUFFIXES:
        raise ConfigError(f"camera file {p}: use one of the suffixes {', '.join(CAMERA_SUFFIXES)}")
    return p


def write_opencv_yaml(camera: CameraModel, path: str | Path) -> None:
    """Write the camera as OpenCV's calibration tools do (the suffix picks YAML, XML or JSON); atomic."""
    check_camera_path(path)

    def write(tmp: Path) -> None:
        try:
            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
            if camera.width and camera.height:  # a camera without its image size is written without it
                fs.write("image_width", camera.width)
                fs.write("image_height", camera.height)
            fs.write("camera_matrix", np.array(camera.K))
            fs.write("distortion_coefficients", np.array(camera.dist).reshape(1, -1))
            fs.release()
        except cv2.error:
            raise ConfigError(f"cannot write the camera file {path} (OpenCV refused the name)") from None

    atomic_write(path, write)


def ros_distortion_model(camera: CameraModel) -> str | None:
    """The ROS distortion_model of the camera's distortion: plumb_bob (4-5 terms), rational_polynomial (8), or
    None for 12 and 14 terms (thin prism, tilted sensor), which no ROS model names."""
    n = camera.dist.size
    return "plumb_bob" if n <= 5 else "rational_polynomial" if n == 8 else None


def write_ros_yaml(camera: CameraModel, path: str | Path, name: str = "camera") -> None:
    """Write the camera as a ROS camera_info YAML (plumb_bob for 5 coefficients, rational_polynomial for 8).

    Raises ConfigError for 12 or 14 coefficients: ROS has no distortion model for them."""
    model = ros_distortion_model(camera)
    if model is None:
        raise ConfigError(f"camera file {path}: {camera.dist.size} distortion coefficients (thin prism"
                          f"{', tilted sensor' if camera.dist.size == 14 else ''}) have no ROS distortion model "
                          "(plumb_bob has 5, rational_polynomial 8): use the OpenCV camera file")
    d = np.array(camera.dist).reshape(-1)
    if d.size < 5:
        d = np.concatenate([d, np.zeros(5 - d.size)])
    K = np.array(camera.K)
    P = np.hstack([K, np.zeros((3, 1))])
    data = {
        "image_width": camera.width,
        "image_height": camera.height,
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
        "distortion_model": model,
        "distortion_coefficients": {"rows": 1, "cols": int(d.size), "data": d.tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).reshape(-1).tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.reshape(-1).tolist()},
    }
    atomic_write(path, lambda p: p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8"))
