"""CameraModel: intrinsics, distortion and image size; OpenCV FileStorage YAML and ROS camera_info YAML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from .errors import CalibrationError


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV distortion.

    K : array, shape (3, 3), pixels
    dist : array, shape (n,), OpenCV order (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]])
    width, height : image size in pixels (0, 0 when the file does not say: taken from the first image)
    """

    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise CalibrationError(f"camera matrix must be 3x3 finite numbers, got shape {K.shape}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise CalibrationError(f"distortion must have 4, 5, 8, 12 or 14 finite values, got {dist.size}")
        if int(self.width) < 0 or int(self.height) < 0 or (int(self.width) == 0) != (int(self.height) == 0):
            raise CalibrationError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist if dist.size else np.zeros(5))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera at another resolution (same field of view; distortion is scale free)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return CameraModel(K, self.dist.copy(), width, height)

    def for_image(self, width: int, height: int) -> CameraModel:
        """This camera for an image of the given size: itself, or scaled if the aspect ratio matches.

        Raises CalibrationError when the image cannot come from this camera.
        """
        if (width, height) == (self.width, self.height):
            return self
        if self.width == 0:
            return CameraModel(self.K, self.dist, width, height)
        if abs(width / height - self.width / self.height) > 0.01:
            raise CalibrationError(
                f"image is {width}x{height} but the camera was calibrated at {self.width}x{self.height} "
                "(different aspect ratio): calibrate the camera at this resolution"
            )
        return self.scaled(width, height)

    def undistort_points(self, points_px: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (n, 2) -> ideal pinhole pixel coordinates (n, 2) under the same K."""
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist):
            return pts.reshape(-1, 2).copy()
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
        und = cv2.undistortPoints(pts, self.K, self.dist, R=None, P=self.K, criteria=crit)
        return und.reshape(-1, 2)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project points in the camera frame (n, 3) to distorted pixels (n, 2)."""
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return img.reshape(-1, 2)


def reference_camera(width: int = 640, height: int = 480) -> CameraModel:
    """The camera of the reference work (fx 748, fy 749, cx 317, cy 249 at 640x480), without distortion."""
    K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
    return CameraModel(K, np.zeros(5), 640, 480).scaled(width, height)


def _read_opencv_yaml(path: Path) -> CameraModel:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{path}: not a readable OpenCV YAML file")
        K = fs.getNode("camera_matrix").mat()
        if K is None or K.shape != (3, 3):
            raise CalibrationError(f"{path}: no 'camera_matrix' in the file")
        dnode = fs.getNode("distortion_coefficients")
        dist = dnode.mat() if not dnode.empty() else None
        w, h = fs.getNode("image_width"), fs.getNode("image_height")
        # without image_width/image_height the camera is assumed to be used at its calibrated resolution
        width, height = (0, 0) if w.empty() or h.empty() else (int(w.real()), int(h.real()))
    finally:
        fs.release()
    return CameraModel(K, np.zeros(5) if dist is None else dist.reshape(-1), width, height)


def _read_ros_yaml(data: dict, path: Path) -> CameraModel:
    try:
        K = np.array(data["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        dist = np.array(data.get("distortion_coefficients", {}).get("data", [0] * 5), dtype=np.float64)
        return CameraModel(K, dist, int(data["image_width"]), int(data["image_height"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}: malformed ROS camera_info YAML ({exc})") from None


def load_camera(path: str | Path) -> CameraModel:
    """Read a camera file, detecting OpenCV FileStorage YAML or ROS camera_info YAML."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"camera file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CalibrationError(f"camera file {path} cannot be read: {exc.strerror}") from None
    if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:
        try:
            return _read_opencv_yaml(path)
        except (cv2.error, SystemError):
            raise CalibrationError(f"{path}: malformed OpenCV YAML camera file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if isinstance(data, dict) and "camera_matrix" in data:
        return _read_ros_yaml(data, path)
    raise CalibrationError(
        f"{path}: not a camera file (expected OpenCV YAML with camera_matrix or ROS camera_info YAML)"
    )


def write_opencv_yaml(camera: CameraModel, path: str | Path) -> None:
    """Write the camera as OpenCV's calibration tools do."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", camera.width)
    fs.write("image_height", camera.height)
    fs.write("camera_matrix", camera.K)
    fs.write("distortion_coefficients", camera.dist.reshape(1, -1))
    fs.release()


def write_ros_yaml(camera: CameraModel, path: str | Path, name: str = "camera") -> None:
    """Write the camera as a ROS camera_info YAML (plumb_bob for 5 coefficients, rational_polynomial else)."""
    d = camera.dist.reshape(-1)
    K = camera.K
    P = np.hstack([K, np.zeros((3, 1))])
    data = {
        "image_width": camera.width,
        "image_height": camera.height,
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
        "distortion_model": "plumb_bob" if d.size <= 5 else "rational_polynomial",
        "distortion_coefficients": {"rows": 1, "cols": int(d.size), "data": d.tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).reshape(-1).tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.reshape(-1).tolist()},
    }
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
