"""Sub-pixel edge-line corners: the marker's outer black/white edge is located at sub-pixel precision at many
points along each side, those points are undistorted, a straight line is fitted per side, and adjacent lines
are intersected. Lines are fitted in the ideal (undistorted) pinhole image where a straight edge stays
straight, so lens distortion does not bend them."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from ..camera.model import CameraModel



def _line_intersection(l1: np.ndarray, l2: np.ndarray) -> np.ndarray:
    """Intersection of two lines given as (a, b, c) with a x + b y = c."""
    A = np.array([l1[:2], l2[:2]])
    return np.linalg.solve(A, np.array([l1[2], l2[2]]))


def _fit_line(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total least squares line through points (n, 2) -> ((a, b, c), rms distance), a^2+b^2=1."""
    w = weights / weights.sum()
    mean = (points * w[:, None]).sum(0)
    d = points - mean
    cov = (d * w[:, None]).T @ d
    evals, evecs = np.linalg.eigh(cov)
    normal = evecs[:, 0]
    dist = d @ normal
    rms = float(np.sqrt((w * dist**2).sum()))
    return np.array([normal[0], normal[1], normal @ mean]), rms


def _edge_points(
    gray: np.ndarray, corners: np.ndarray, search_px: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sub-pixel positions of the dark-to-bright edge along each side k (corner k -> k+1), distorted px.

    At samples along each side, the intensity profile along the outward normal is read at 0.25 px steps;
    the edge is the centroid of the positive derivative in a +-1.5 px window re-centred on the centroid,
    which for a blurred step edge is the edge itself whatever the (symmetric) blur. All four sides are
    sampled in one pass. Returns per side (points (n, 2), strength (n,)).
    """
    p0 = corners
    side = np.roll(corners, -1, axis=0) - corners
    length = np.linalg.norm(side, axis=1)
    u = side / length[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    outward = np.einsum("ij,ij->i", n, p0 + side / 2 - corners.mean(0))
    n[outward < 0] *= -1
    margin = np.minimum(0.3, (search_px + 1.5) / length)
    count = int(np.clip(length.min() * (1 - 2 * margin.max()), 6, 100))
    t = margin[:, None] + np.linspace(0.0, 1.0, count)[None, :] * (1 - 2 * margin[:, None])  # (4, count)
    base = p0[:, None, :] + t[:, :, None] * side[:, None, :]  # (4, count, 2)
    step = 0.25
    s = np.arange(-search_px, search_px + 1e-9, step)
    pts = base[:, :, None, :] + s[None, None, :, None] * n[:, None, None, :]  # (4, count, ns, 2)
    ns = s.size
    maps = pts.reshape(4 * count, ns, 2).astype(np.float32)
    prof = cv2.remap(gray, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = cv2.GaussianBlur(prof, (0, 0), sigmaX=1.0, sigmaY=1e-3)  # along the profile only
    deriv = np.clip(prof[:, 2:] - prof[:, :-2], 0, None)  # central difference, positive part
    sm = s[1:-1]
    # start at the derivative peak, then re-centre a +-1.5 px window on the centroid
    centre = sm[np.argmax(deriv, axis=1)]
    half = 1.5
    for _ in range(3):
        w = deriv * (np.abs(sm[None, :] - centre[:, None]) <= half)
        tot = w.sum(1)
        centre = np.where(tot > 0, (w @ sm) / np.maximum(tot, 1e-12), centre)
    strength = deriv.max(1)
    ok = (np.abs(centre) < search_px - half * 0.5) & (strength > 0)
    edge = base.reshape(-1, 2) + centre[:, None] * np.repeat(n, count, axis=0)
    ok = ok.reshape(4, count)
    edge = edge.reshape(4, count, 2)
    strength = strength.reshape(4, count)
    return [(edge[k][ok[k]], strength[k][ok[k]]) for k in range(4)]


def refine_corners_lines(
    gray: np.ndarray, corners_px: np.ndarray, camera: CameraModel | None, search_px: float = 3.0,
    passes: int = 2, origin: tuple[int, int] = (0, 0),
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Refine a marker's four corners by edge-line fitting.

    gray : float32 image, or a crop of it whose top-left pixel is ``origin`` in the full image;
    corners_px : (4, 2) initial corners (distorted pixels of the full image).
    Returns (corners_px (4, 2), corners_ideal_px (4, 2), edge_rms_px) or None when an edge is not found.
    """
    corners = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    ideal = None
    rms_all = 0.0
    for p in range(passes):
        if not np.all(np.isfinite(corners)):
            return None
        side_len = np.mean(np.linalg.norm(corners - np.roll(corners, -1, 0), axis=1))
        search = min(search_px if p == 0 else min(search_px, 3.0) * 0.6, max(1.0, 0.18 * side_len))
        sides = _edge_points(gray, corners - origin, search)
        if min(len(pts) for pts, _ in sides) < 4:
            return None
        allpts = np.vstack([pts for pts, _ in sides]) + origin
        und_all = camera.undistort_points(allpts) if camera is not None else allpts
        splits = np.cumsum([len(pts) for pts, _ in sides])[:-1]
        lines = []
        rms_all = 0.0
        for und, (_, strength) in zip(np.split(und_all, splits), sides, strict=True):
            line, rms = _fit_line(und, strength)
            # one robust pass: drop points far from the line, refit
            dist = np.abs(und @ line[:2] - line[2])
            keep = dist < max(3.0 * rms, 0.05)
            if keep.sum() >= 4 and keep.sum() < len(und):
                line, rms = _fit_line(und[keep], strength[keep])
            lines.append(line)
            rms_all += rms**2
        # corner k is the intersection of side k-1 (from corner k-1 to k) and side k (k to k+1)
        try:
            ideal = np.array([_line_intersection(lines[(k - 1) % 4], lines[k]) for k in range(4)])
        except np.linalg.LinAlgError:
            return None
        if camera is not None and np.any(camera.dist):
            corners = camera.distort_points(ideal)
        else:
            corners = ideal.copy()
    if ideal is None or not np.all(np.isfinite(ideal)):
        return None
    return corners, ideal, float(np.sqrt(rms_all / 4))
