"""Shared helpers: the third-party data in tests/data, synthetic marker projections, small rendered scenes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from jointvision.geometry import axis_angle_matrix
from jointvision.markers.detect import MarkerDetection
from jointvision.markers.pose import marker_object_points

DATA = Path(__file__).resolve().parent / "data" / "opencv_contrib_aruco"
K_REF = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def data_dir() -> Path:
    """The third-party photos and files in tests/data (see its README for their origin and licence)."""
    return DATA


def look(distance_mm: float, oblique_deg: float, azimuth_deg: float, target=(8.0, 0.0, 0.0)):
    """cam_R_world, cam_t_world of a camera looking at ``target`` from an oblique direction."""
    ob, az = math.radians(oblique_deg), math.radians(azimuth_deg)
    d = np.array([math.sin(ob) * math.cos(az), math.sin(ob) * math.sin(az), math.cos(ob)])
    c = np.asarray(target) + distance_mm * d
    z = -d
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c


def project(X: np.ndarray, K: np.ndarray = K_REF) -> np.ndarray:
    return np.stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]], axis=1)


def synthetic_pair(
    angle_deg: float, axis=(0.0, 1.0, 0.0), hinge=(8.0, 0.0, -3.0), distance_mm: float = 120.0,
    oblique_deg: float = 22.0, azimuth_deg: float = 30.0, noise_px: float = 0.0, rng=None,
    marker_mm: float = 9.0, spacing_mm: float = 16.0, zero_R: np.ndarray | None = None,
) -> list[MarkerDetection]:
    """Detections (ids 30, 42) of exactly projected marker corners, optionally with corner noise."""
    rng = rng or np.random.default_rng(0)
    obj = marker_object_points(marker_mm)
    R, t = look(distance_mm, oblique_deg, azimuth_deg, (spacing_mm / 2, 0.0, 0.0))
    A = axis_angle_matrix(np.asarray(axis, float), math.radians(angle_deg))
    hp = np.asarray(hinge, float)
    Rd = A @ (zero_R if zero_R is not None else np.eye(3))
    td = hp + A @ (np.array([spacing_mm, 0.0, 0.0]) - hp)
    cp = project(obj @ R.T + t) + rng.normal(0, noise_px, (4, 2))
    cd = project((obj @ Rd.T + td) @ R.T + t) + rng.normal(0, noise_px, (4, 2))
    return [MarkerDetection(30, cp, cp.copy()), MarkerDetection(42, cd, cd.copy())]


def synthetic_cam_t_dist(angle_deg: float, hinge=(8.0, 0.0, -3.0), axis=(0.0, 1.0, 0.0), **view) -> np.ndarray:
    """cam_t_dist of ``synthetic_pair`` with the same arguments (default view)."""
    R, t = look(view.get("distance_mm", 120.0), view.get("oblique_deg", 22.0), view.get("azimuth_deg", 30.0),
                (8.0, 0.0, 0.0))
    A = axis_angle_matrix(np.asarray(axis, float), math.radians(angle_deg))
    hp = np.asarray(hinge, float)
    return R @ (hp + A @ (np.array([16.0, 0.0, 0.0]) - hp)) + t


def synthetic_markers(
    angle_deg: float, link_T_markers: dict[int, tuple[str, np.ndarray]], distance_mm: float = 130.0,
    oblique_deg: float = 22.0, azimuth_deg: float = 30.0, noise_px: float = 0.0, rng=None, marker_mm: float = 9.0,
    hide=(),
) -> list[MarkerDetection]:
    """Detections of exactly projected corners (plus noise) of markers on the two links of ``synthetic_pair``'s
    joint (y axis, hinge (8, 0, -3), spacing 16 mm): ``link_T_markers`` maps each id to its link ('proximal' or
    'distal') and its pose in that link's frame; markers in ``hide`` or facing away are left out."""
    rng = rng or np.random.default_rng(0)
    R, t = look(distance_mm, oblique_deg, azimuth_deg, (8.0, 0.0, 0.0))
    A = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), math.radians(angle_deg))
    hp = np.array([8.0, 0.0, -3.0])
    cam_T = {"proximal": np.eye(4), "distal": np.eye(4)}
    cam_T["proximal"][:3, :3], cam_T["proximal"][:3, 3] = R, t
    p_T_d = np.eye(4)
    p_T_d[:3, :3], p_T_d[:3, 3] = A, hp + A @ (np.array([16.0, 0.0, 0.0]) - hp)
    cam_T["distal"] = cam_T["proximal"] @ p_T_d
    out = []
    for i, (link, link_T_m) in sorted(link_T_markers.items()):
        T = cam_T[link] @ link_T_m
        if i in hide or T[:3, 3] @ T[:3, 2] >= 0:
            continue
        c = project(marker_object_points(marker_mm) @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, noise_px, (4, 2))
        out.append(MarkerDetection(i, c, c.copy()))
    return out
