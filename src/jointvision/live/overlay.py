"""The picture of the live view: the camera image with the detected markers, their axes, the hinge axis and the
angle drawn on it, scaled down to at most ``max_width`` pixels, as JPEG. Drawn on the web view's own thread."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..io.sinks import TrackRow
from ..joint.estimator import JointEstimate
from ..joint.model import JointModel

PROXIMAL_BGR = (80, 220, 80)
DISTAL_BGR = (40, 160, 255)
HINGE_BGR = (0, 230, 255)
AXES_BGR = ((60, 60, 255), (60, 255, 60), (255, 120, 60))  # x red, y green, z blue


def _points(T: np.ndarray, pts_mm: np.ndarray) -> np.ndarray:
    return pts_mm @ T[:3, :3].T + T[:3, 3]


def draw_overlay(image: np.ndarray, est: JointEstimate | None, row: TrackRow, model: JointModel,
                 camera: CameraModel, max_width: int = 960) -> np.ndarray:
    """A BGR picture of ``image`` (grey or BGR) with the estimate drawn on it."""
    h, w = image.shape[:2]
    scale = min(1.0, max_width / w)
    small = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA) \
        if scale < 1.0 else image
    pic = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR) if small.ndim == 2 else small.copy()
    thick = max(1, round(2 * pic.shape[1] / 960))

    def px(p: np.ndarray) -> np.ndarray:
        return np.round(p * scale * 16).astype(np.int32)  # 4 fractional bits

    if est is not None:
        cam = camera.for_image(w, h)
        for det in est.detections:
            color = PROXIMAL_BGR if model.role(det.marker_id).startswith("proximal") else DISTAL_BGR
            cv2.polylines(pic, [px(det.corners_px)], True, color, thick, cv2.LINE_AA, shift=4)
        s = model.marker_mm
        for T in (est.cam_T_prox, est.cam_T_dist):
            if T is None:
                continue
            o_axes = _points(T, np.array([[0, 0, 0], [s, 0, 0], [0, s, 0], [0, 0, s]], float))
            if np.any(o_axes[:, 2] <= 0):
                continue
            p = px(cam.project(o_axes))
            for k in range(3):
                cv2.line(pic, tuple(p[0]), tuple(p[k + 1]), AXES_BGR[k], thick, cv2.LINE_AA, shift=4)
        if est.cam_T_prox is not None:
            axis = np.asarray(model.angle_axis, float)
            if model.hinge_point_mm is not None:
                centre = np.asarray(model.hinge_point_mm, float)
            elif est.cam_T_dist is not None:  # half-way to the distal marker
                d = est.cam_T_dist[:3, 3] - est.cam_T_prox[:3, 3]
                centre = 0.5 * (est.cam_T_prox[:3, :3].T @ d)
            else:
                centre = np.zeros(3)
            ends = _points(est.cam_T_prox, np.array([centre - 1.5 * s * axis, centre + 1.5 * s * axis]))
            if np.all(ends[:, 2] > 0):
                p = px(cam.project(ends))
                cv2.line(pic, tuple(p[0]), tuple(p[1]), HINGE_BGR, thick, cv2.LINE_AA, shift=4)
    text = (f"{row.angle_deg:+7.2f} deg" if row.has_angle and math.isfinite(row.angle_deg) else "  -  deg")
    text += f"  {row.status}"
    font = 0.5 + 0.5 * pic.shape[1] / 960
    org = (8, int(24 * font + 6))
    cv2.putText(pic, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(pic, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, (255, 255, 255), thick, cv2.LINE_AA)
    return pic


def to_jpeg(picture: np.ndarray, quality: int = 80) -> bytes:
    import simplejpeg

    return simplejpeg.encode_jpeg(np.ascontiguousarray(picture), quality=quality, colorspace="BGR")
