"""CameraModel: the only camera class (intrinsics, OpenCV distortion, image size); the simulator renders through it."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import ConfigError

#: largest image side accepted, px (larger sizes are taken as a wrong file, not a camera)
MAX_IMAGE_SIDE_PX = 100_000


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Pinhole camera with OpenCV distortion (compared by identity; ``key`` identifies its parameters).

    K : array, shape (3, 3), pixels: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)
    dist : array, shape (n,), OpenCV order (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]])
    width, height : image size in pixels (0, 0 when the file does not say: taken from the first image)

    Raises ConfigError for a matrix that is not of that form or values that no camera has.
    """

    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        dist = np.array(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ConfigError(f"camera matrix must be 3x3 finite numbers, got shape {K.shape}")
        fx, fy = K[0, 0], K[1, 1]
        if not (1.0 <= fx < 1e7 and 1.0 <= fy < 1e7 and 0.05 <= fx / fy <= 20.0):
            raise ConfigError(f"focal lengths must be 1-1e7 px and of similar size, got fx={fx:g}, fy={fy:g}")
        if K[2, 2] != 1.0 or K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0:
            raise ConfigError(
                "camera matrix must have the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got "
                + np.array2string(K, precision=4, separator=", ").replace("\n", "")
            )
        if abs(K[0, 1]) > 1e-6 * fx:
            raise ConfigError(f"camera matrix has a skew term K[0,1] = {K[0, 1]:g}: cameras with skew are not "
                              "supported (calibrate without it, as OpenCV does by default)")
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise ConfigError(f"distortion must have 4, 5, 8, 12 or 14 finite values, got {dist.size}")
        if np.abs(dist).max(initial=0.0) > 1e4:
            raise ConfigError(f"distortion coefficient {np.abs(dist).max():g} is far beyond any lens")
        w, h = self.width, self.height
        for name, v in (("width", w), ("height", h)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= v <= MAX_IMAGE_SIDE_PX:
                raise ConfigError(f"image {name} must be a whole number of pixels in 0..{MAX_IMAGE_SIDE_PX}, got {v!r}")
        if (w == 0) != (h == 0):
            raise ConfigError(f"image size must be positive, got {w}x{h}")
        span_x, span_y = (w, h) if w else (2 * fx, 2 * fy)
        if not (-span_x <= K[0, 2] <= 2 * span_x and -span_y <= K[1, 2] <= 2 * span_y):
            raise ConfigError(f"principal point ({K[0, 2]:g}, {K[1, 2]:g}) px lies far outside the image")
        K.setflags(write=False)
        dist = dist if dist.size else np.zeros(5)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(w))
        object.__setattr__(self, "height", int(h))

    @property
    def key(self) -> tuple[bytes, bytes, int, int]:
        """The parameters as a hashable value (for caches)."""
        return self.K.tobytes(), self.dist.tobytes(), self.width, self.height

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

        Raises ConfigError when the image cannot come from this camera.
        """
        if (width, height) == (self.width, self.height):
            return self
        if self.width == 0:
            return CameraModel(self.K, self.dist, width, height)
        if abs(width / height - self.width / self.height) > 0.01:
            raise ConfigError(
                f"image is {width}x{height} but the camera was calibrated at {self.width}x{self.height} "
                "(different aspect ratio): calibrate the camera at this resolution"
            )
        return self.scaled(width, height)

    def check_image(self, width: int, height: int) -> None:
        """ConfigError when an image of this size cannot come from this camera (see ``for_image``)."""
        self.for_image(width, height)

    def undistort_points(self, points_px: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (n, 2) -> ideal pinhole pixel coordinates (n, 2) under the same K."""
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist):
            return pts.reshape(-1, 2).copy()
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
        und = cv2.undistortPoints(pts, self.K, self.dist, R=None, P=self.K, criteria=crit)
        return und.reshape(-1, 2)

    def distort_points(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixel coordinates (n, 2) -> distorted pixel coordinates (n, 2) (``undistort_points``'s
        inverse)."""
        p = np.asarray(ideal_px, dtype=np.float64).reshape(-1, 2)
        K = self.K
        xn = (p[:, 0] - K[0, 2]) / K[0, 0]
        yn = (p[:, 1] - K[1, 2]) / K[1, 1]
        return self.project(np.stack([xn, yn, np.ones_like(xn)], axis=1))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project points in the camera frame (n, 3) to distorted pixels (n, 2)."""
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return img.reshape(-1, 2)


def reference_camera(
    width: int = 640, height: int = 480, dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
) -> CameraModel:
    """The camera of the reference work (fx 748, fy 749, cx 317, cy 249 at 640x480), K scaled to width x height."""
    K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
    return CameraModel(K, np.asarray(dist, dtype=np.float64), 640, 480).scaled(width, height)
