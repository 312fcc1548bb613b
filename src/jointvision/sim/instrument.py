"""The simulated instrument's geometry: its markers on two links about a hinge, the joint's relative pose at an
angle, and a camera's view of it (no rendering: ``sim.render`` draws it)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import check_axis, make_transform, rotvec_to_matrix

# --------------------------------------------------------------------------------------------- data types
LINKS = ("proximal", "distal")


@dataclass(frozen=True)
class SimMarker:
    """An extra marker glued rigidly on a link: ``link`` "proximal" or "distal", its pose ``link_T_marker`` in
    the frame of that link's primary marker (the proximal or the distal marker) given as a rotation vector
    ``rotvec_deg`` and a translation ``position_mm``. It has the primary markers' size and platform."""

    link: str
    marker_id: int
    rotvec_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.link not in LINKS:
            raise ValueError(f"SimMarker {self.marker_id}: link must be one of {LINKS}, got {self.link!r}")

    @property
    def link_T_marker(self) -> np.ndarray:
        """The marker's pose in the frame of its link's primary marker (4x4)."""
        R = rotvec_to_matrix(np.radians(np.asarray(self.rotvec_deg, dtype=np.float64)))
        return make_transform(R, np.asarray(self.position_mm, dtype=np.float64))


@dataclass(frozen=True)
class InstrumentGeometry:
    """The two links and their markers.

    ``hinge_axis``, ``hinge_point_mm`` and ``spacing_mm`` are given in the proximal link's frame, which is the
    proximal marker's frame when that marker is glued square (``axis_tilt_deg`` 0). ``axis_tilt_deg`` is a
    placement error of the proximal marker: the marker is turned so that, in its own frame, the hinge axis is
    tilted by that angle from ``hinge_axis``, towards the direction ``axis_tilt_direction_deg`` in the plane
    perpendicular to the axis (see ``tilt_direction``: for the y axis 0 deg tilts it towards the marker's
    +z, 90 deg towards its +x, i.e. the marker glued turned in its own plane). ``mount_error_deg`` is the
    distal marker's placement error (rotation vector, distal frame). ``extra_markers`` are further markers
    rigid on the links (see ``SimMarker``), with ids unique and different from ``proximal_id`` and
    ``distal_id``. ``axial_slide_mm_per_deg`` makes the joint no pin: the distal link also slides along the
    hinge axis, by that much per degree of bend (as a joint with play or a flexure might).
    """

    marker_mm: float = 9.0
    platform_mm: float = 11.0
    spacing_mm: float = 16.0  # centre-to-centre at rest, along +x
    hinge_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)  # proximal link frame, normalized on use
    hinge_point_mm: tuple[float, float, float] = (8.0, 0.0, -3.0)
    mount_error_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rotation vector, distal frame
    axis_tilt_deg: float = 0.0  # proximal marker placement error: tilt of the hinge axis in its frame
    axis_tilt_direction_deg: float = 0.0
    dictionary: int = cv2.aruco.DICT_4X4_50
    proximal_id: int = 30
    distal_id: int = 42
    extra_markers: tuple[SimMarker, ...] = ()
    axial_slide_mm_per_deg: float = 0.0

    def __post_init__(self) -> None:
        seen = {self.proximal_id, self.distal_id}
        if len(seen) != 2:
            raise ValueError(f"proximal_id and distal_id must differ, both are {self.proximal_id}")
        for m in self.extra_markers:
            if not isinstance(m, SimMarker):
                raise ValueError(f"extra_markers must be SimMarker, got {m!r}")
            if m.link not in LINKS:
                raise ValueError(f"extra marker {m.marker_id}: link must be one of {LINKS}, got {m.link!r}")
            if m.marker_id in seen:
                raise ValueError(f"extra marker id {m.marker_id} is used twice (primary ids {self.proximal_id}, "
                                 f"{self.distal_id})")
            seen.add(m.marker_id)

    @property
    def prox_R_link(self) -> np.ndarray:
        """Rotation from the proximal link frame to the proximal marker frame (identity when square)."""
        a = check_axis(self.hinge_axis)
        d = tilt_direction(a, self.axis_tilt_direction_deg)
        return rotvec_to_matrix(np.cross(a, d) * math.radians(self.axis_tilt_deg))

    @property
    def true_axis(self) -> np.ndarray:
        """The hinge axis in the proximal marker frame (unit vector), where the estimator must find it."""
        return self.prox_R_link @ check_axis(self.hinge_axis)


# ----------------------------------------------------------------------------------------------- geometry
def tilt_direction(axis: Sequence[float] | np.ndarray, direction_deg: float) -> np.ndarray:
    """Unit vector perpendicular to ``axis`` at ``direction_deg`` from the reference perpendicular ``e1``
    towards ``e2 = axis x e1``; ``e1`` is the marker's +z made perpendicular to the axis (its +x for an axis
    within 25 deg of z). For the y axis: 0 deg = +z, 90 deg = +x; for the z axis: 0 deg = +x, 90 deg = +y."""
    a = check_axis(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = check_axis(ref - (ref @ a) * a)
    e2 = np.cross(a, e1)
    phi = math.radians(direction_deg)
    return math.cos(phi) * e1 + math.sin(phi) * e2


def look_at(
    distance_mm: float,
    oblique_deg: float,
    azimuth_deg: float = 0.0,
    roll_deg: float = 0.0,
    target_mm: Sequence[float] = (8.0, 0.0, 0.0),
) -> np.ndarray:
    """Camera at `distance_mm` from target, its optical axis tilted `oblique_deg` away from the proximal
    marker normal (+z) in the direction given by azimuth_deg (rotation about +z), rolled about its optical
    axis by roll_deg; the camera looks at the target, markers face the camera. Returns cam_T_prox.

    At oblique 0 and roll 0 the markers appear upright (marker +y = image up, +x = image right)."""
    ob, az = math.radians(oblique_deg), math.radians(azimuth_deg)
    direction = np.array([math.sin(ob) * math.cos(az), math.sin(ob) * math.sin(az), math.cos(ob)])
    tilt = rotvec_to_matrix(ob * np.array([-math.sin(az), math.cos(az), 0.0]))  # takes +z to `direction`
    prox_R_cam = tilt @ np.diag([1.0, -1.0, -1.0]) @ rotvec_to_matrix([0.0, 0.0, math.radians(roll_deg)])
    centre = np.asarray(target_mm, dtype=np.float64) + distance_mm * direction
    return np.linalg.inv(make_transform(prox_R_cam, centre))


def prox_T_dist(geom: InstrumentGeometry, angle_deg: float) -> np.ndarray:
    """Distal marker pose in the proximal marker frame at joint angle `angle_deg` (right-handed about the
    true hinge axis)."""
    axis = check_axis(geom.hinge_axis)
    p = np.asarray(geom.hinge_point_mm, dtype=np.float64)
    turn = make_transform(rotvec_to_matrix(axis * math.radians(angle_deg)),
                          axis * (geom.axial_slide_mm_per_deg * angle_deg))
    hinge = make_transform(t=p) @ turn @ make_transform(t=-p)
    rest = make_transform(t=(geom.spacing_mm, 0.0, 0.0))
    mount = make_transform(rotvec_to_matrix(np.radians(np.asarray(geom.mount_error_deg, dtype=np.float64))))
    link = make_transform(geom.prox_R_link) if geom.axis_tilt_deg else np.eye(4)
    return link @ hinge @ rest @ mount


def marker_poses(geom: InstrumentGeometry, cam_T_prox: np.ndarray, angle_deg: float) -> dict[int, np.ndarray]:
    """Camera pose (4x4) of every marker of the instrument by id, at joint angle ``angle_deg``: the proximal
    marker, the distal marker, then the extra markers in their order."""
    cam_T_prox = np.asarray(cam_T_prox, dtype=np.float64)
    cam_T_dist = cam_T_prox @ prox_T_dist(geom, angle_deg)
    return with_extras(geom, {geom.proximal_id: cam_T_prox, geom.distal_id: cam_T_dist}, cam_T_prox, cam_T_dist)


def with_extras(
    geom: InstrumentGeometry, poses: dict[int, np.ndarray], cam_T_prox: np.ndarray, cam_T_dist: np.ndarray
) -> dict[int, np.ndarray]:
    """``poses`` with the camera poses of ``geom``'s extra markers added (in place; returned)."""
    for m in geom.extra_markers:
        poses[m.marker_id] = (cam_T_prox if m.link == "proximal" else cam_T_dist) @ m.link_T_marker
    return poses
