"""Plausibility checks of a camera model: focal lengths and principal point for the image size, tangential
terms, and a distortion that folds the image."""

from __future__ import annotations

import math

import cv2
import numpy as np

from .model import CameraModel


def _fold_free(camera: CameraModel, samples: int = 41) -> tuple[bool, str]:
    """True if the distortion mapping is one-to-one over the frame (positive Jacobian determinant)."""
    K, d = camera.K, camera.dist
    w, h = camera.width or 2 * K[0, 2], camera.height or 2 * K[1, 2]
    # normalised coordinates of the frame under the pinhole model, with a margin for barrel distortion
    xs = np.linspace(-K[0, 2] / K[0, 0], (w - K[0, 2]) / K[0, 0], samples) * 1.1
    ys = np.linspace(-K[1, 2] / K[1, 1], (h - K[1, 2]) / K[1, 1], samples) * 1.1
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.ones(X.size)], axis=1)
    eps = 1e-5

    def proj(p: np.ndarray) -> np.ndarray:
        return cv2.projectPoints(p, np.zeros(3), np.zeros(3), np.eye(3), d)[0].reshape(-1, 2)

    base = proj(pts)
    dx = (proj(pts + [eps, 0, 0]) - base) / eps
    dy = (proj(pts + [0, eps, 0]) - base) / eps
    det = dx[:, 0] * dy[:, 1] - dx[:, 1] * dy[:, 0]
    bad = det <= 0.05
    if bad.any():
        i = int(np.argmax(bad))
        u = K[0, 0] * pts[i, 0] + K[0, 2]
        v = K[1, 1] * pts[i, 1] + K[1, 2]
        return False, f"the distortion folds the image near pixel ({u:.0f}, {v:.0f})"
    return True, ""


def folds_image(camera: CameraModel) -> bool:
    """True if the distortion folds the image (is not one-to-one over the frame and a margin around it)."""
    return not _fold_free(camera)[0]


def check_camera(camera: CameraModel) -> list[str]:
    """Warnings (empty if plausible): focal lengths, principal point, and a distortion that folds the image."""
    out = []
    K = camera.K
    w, h = camera.width, camera.height
    if w and h:
        for name, f, size in (("fx", K[0, 0], w), ("fy", K[1, 1], h)):
            fov = 2 * math.degrees(math.atan(size / (2 * f)))
            if not 5 <= fov <= 150:
                out.append(f"{name} {f:.1f} px gives a {fov:.0f} deg field of view over {size} px: implausible")
        if not 0.25 * w <= K[0, 2] <= 0.75 * w or not 0.25 * h <= K[1, 2] <= 0.75 * h:
            out.append(f"principal point ({K[0, 2]:.0f}, {K[1, 2]:.0f}) is far from the image centre "
                       f"({w / 2:.0f}, {h / 2:.0f})")
    ratio = K[0, 0] / K[1, 1]
    if not 0.9 <= ratio <= 1.1:
        out.append(f"fx/fy = {ratio:.3f}: pixels that far from square are unusual")
    d = camera.dist
    if d.size >= 4 and max(abs(d[2]), abs(d[3])) > 0.05:
        out.append(f"tangential distortion p1 {d[2]:.3g}, p2 {d[3]:.3g} is not physical (expect |p| < 0.01): "
                   "recalibrate with more, better spread views")
    ok, why = _fold_free(camera)
    if not ok:
        out.append(why + ": the distortion model does not stay monotonic over the frame")
    return out
