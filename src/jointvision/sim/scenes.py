"""Named simulated scenes (the accuracy benchmarks of the core issue) and motion sequences."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from ..camera.model import CameraModel, reference_camera
from ..geometry import make_transform
from .instrument import InstrumentGeometry, SimMarker, look_at
from .motion import Motion
from .render import ChainFrame, Imaging, SimFrame, render, render_chain

#: hinge geometries: an out-of-plane axis (the markers turn in their own plane) and an in-plane axis
GEOMETRIES = {
    "z": InstrumentGeometry(spacing_mm=18.0, hinge_axis=(0.0, 0.0, 1.0), hinge_point_mm=(9.0, 0.0, 0.0)),
    "y": InstrumentGeometry(spacing_mm=16.0, hinge_axis=(0.0, 1.0, 0.0), hinge_point_mm=(8.0, 0.0, -3.0)),
}

#: the sim source's distal marker is glued 1-2 deg off its platform, so that 'zero' has something to measure
SIM_MOUNT_ERROR_DEG = (1.5, -1.0, 2.0)


@dataclass(frozen=True)
class SceneSpec:
    """A family of views: camera resolution, distance and obliqueness ranges, imaging degradations."""

    name: str
    width: int
    height: int
    distance_mm: tuple[float, float]
    oblique_deg: tuple[float, float]
    imaging: Imaging
    description: str


SCENES = {
    "near": SceneSpec(
        "near", 640, 480, (105.0, 135.0), (15.0, 30.0), Imaging(blur_px=0.6, noise_sigma=2.0),
        "640x480, markers about 55 px (105-135 mm), light noise and blur",
    ),
    "far": SceneSpec(
        "far", 640, 480, (160.0, 200.0), (15.0, 30.0), Imaging(blur_px=1.0, noise_sigma=4.0, jpeg_quality=85),
        "640x480, markers about 32 px (160-200 mm), noisy, blurred, JPEG 85",
    ),
    "hd": SceneSpec(
        "hd", 1920, 1080, (105.0, 135.0), (15.0, 30.0), Imaging(blur_px=1.0, noise_sigma=2.0),
        "1920x1080, markers about 160 px (105-135 mm)",
    ),
    "webcam": SceneSpec(
        "webcam", 640, 480, (160.0, 200.0), (15.0, 30.0), Imaging(
            blur_px=0.7, noise_sigma=1.0, shot_noise=0.12, bayer=True, denoise=6.0, sharpen_amount=0.8,
            sharpen_radius_px=1.0, vignetting=0.3, field_blur_px=0.6, jpeg_quality=85),
        "640x480, markers about 32 px (160-200 mm) through a webcam's chain: Bayer mosaic, shot noise, "
        "denoising, sharpening (edges overshoot), vignetting, blur growing to the corners, 4:2:0 JPEG 85",
    ),
}


#: the simulated camera's lens: mild barrel distortion (k1, k2, p1, p2, k3)
SIM_DISTORTION = (-0.05, 0.02, 0.0, 0.0, 0.0)


def sim_camera(width: int = 640, height: int = 480) -> CameraModel:
    """The reference work's camera (fx 748, fy 749, cx 317, cy 249 at 640x480) with mild distortion."""
    return reference_camera(width, height, SIM_DISTORTION)


def instrument(
    axis: str, mount_error_deg: tuple[float, float, float] | None = None, axis_tilt_deg: float = 0.0,
    axis_tilt_direction_deg: float = 0.0,
) -> InstrumentGeometry:
    """The simulated instrument bending about ``axis`` ('y' or 'z'), its distal marker glued
    ``mount_error_deg`` off (default SIM_MOUNT_ERROR_DEG), its proximal marker glued so that the hinge axis is
    tilted ``axis_tilt_deg`` from the marker's ``axis`` towards ``axis_tilt_direction_deg`` (see
    ``InstrumentGeometry``)."""
    mount = SIM_MOUNT_ERROR_DEG if mount_error_deg is None else mount_error_deg
    return replace(GEOMETRIES[axis], mount_error_deg=tuple(mount), axis_tilt_deg=float(axis_tilt_deg),
                   axis_tilt_direction_deg=float(axis_tilt_direction_deg))


def link_marker_place(link: str, k: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Where the simulated instrument carries the k-th further marker of ``link`` (a joint file listing them):
    16 mm (as far as the joint's two markers are apart) farther along the link than the one before (towards
    the base on the proximal link, the tip on the distal one), 1 mm deeper, tilted alternately about y and x so
    that no two are coplanar. Returns (rotation vector in deg, position in mm) in the link's first marker's
    frame."""
    sign = -1.0 if link == "proximal" else 1.0
    rot = (0.0, -20.0 * sign, 0.0) if k % 2 == 0 else (15.0 * sign, 0.0, 0.0)
    return rot, (sign * 16.0 * (k + 1), 0.0, -1.0 * (k + 1))


def with_link_markers(geom: InstrumentGeometry, proximal_ids: tuple[int, ...] = (),
                      distal_ids: tuple[int, ...] = ()) -> InstrumentGeometry:
    """``geom`` with further markers of the given ids on each link, at ``link_marker_place``."""
    extra = tuple(SimMarker(link, i, *link_marker_place(link, k))
                  for link, ids in (("proximal", proximal_ids), ("distal", distal_ids)) for k, i in enumerate(ids))
    return replace(geom, extra_markers=extra)


def random_views(
    spec: SceneSpec, axis: str, n: int, seed: int = 0, angle_range_deg: tuple[float, float] = (-40.0, 40.0),
    geometry: InstrumentGeometry | None = None,
) -> Iterator[SimFrame]:
    """``n`` independent frames: random view within the scene's ranges, random angle, fresh noise."""
    rng = np.random.default_rng(seed)
    cam = sim_camera(spec.width, spec.height)
    geom = geometry or GEOMETRIES[axis]
    target = (geom.spacing_mm / 2, 0.0, 0.0)
    for _ in range(n):
        cam_T_prox = look_at(
            rng.uniform(*spec.distance_mm), rng.uniform(*spec.oblique_deg), rng.uniform(0.0, 360.0),
            rng.uniform(-20.0, 20.0), target,
        )
        yield render(cam, geom, cam_T_prox, float(rng.uniform(*angle_range_deg)), spec.imaging, rng)


def sequence(
    motion: Motion, axis: str = "y", scene: str | SceneSpec = "near", seed: int = 0,
    distance_mm: float | None = None, oblique_deg: float = 22.0, azimuth_deg: float = 30.0,
    occlude: dict[int, tuple[float, float]] | None = None, geometry: InstrumentGeometry | None = None,
    pan_mm_s: tuple[float, float] = (0.0, 0.0), tour: bool = False,
) -> Iterator[tuple[float, SimFrame]]:
    """Frames of a motion seen by a camera, fixed unless ``pan_mm_s``: it then moves along its own image x and
    y at that speed (mm/s), so that the markers drift the other way and leave the view. ``occlude``: marker id
    -> (start_s, end_s) hidden. The joint's rate blurs the frames when the scene's ``exposure_s`` is set.
    ``tour``: the camera goes once around the instrument over the sequence (azimuth), its obliqueness swinging
    between 10 and 35 deg, as an instrument turned in front of the camera for 'learn-markers'."""
    spec = SCENES[scene] if isinstance(scene, str) else scene
    rng = np.random.default_rng(seed)
    cam = sim_camera(spec.width, spec.height)
    geom = geometry or GEOMETRIES[axis]
    dist = distance_mm if distance_mm is not None else float(np.mean(spec.distance_mm))
    cam_T_prox = look_at(dist, oblique_deg, azimuth_deg, 0.0, (geom.spacing_mm / 2, 0.0, 0.0))
    t_s, angles = motion.angles()
    rates = motion.rates_deg_s() if spec.imaging.exposure_s > 0 else np.zeros_like(t_s)
    span_s = float(t_s[-1] + t_s[1] - t_s[0]) if len(t_s) > 1 else 1.0
    for t, a, r in zip(t_s, angles, rates, strict=True):
        hidden = [i for i, (t0, t1) in (occlude or {}).items() if t0 <= t < t1]
        view = cam_T_prox
        if tour:
            view = look_at(dist, 22.5 - 12.5 * np.cos(6 * np.pi * t / span_s), azimuth_deg + 360.0 * t / span_s, 0.0,
                           (geom.spacing_mm / 2, 0.0, 0.0))
        if pan_mm_s != (0.0, 0.0):
            view = make_transform(t=(-pan_mm_s[0] * t, -pan_mm_s[1] * t, 0.0)) @ cam_T_prox
        yield float(t), render(cam, geom, view, float(a), spec.imaging, rng, occlude=hidden, rate_deg_s=float(r))


def with_imaging(spec: SceneSpec, **changes: object) -> SceneSpec:
    return replace(spec, imaging=replace(spec.imaging, **changes))


def chain_angles(motion: Motion, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, angles_deg (frames, n_joints)) of a chain's joints: joint k moves as ``motion`` scaled by 0.75^k, a
    smooth motion a quarter period later per joint (so that the joints do not move in step)."""
    t_s, a = motion.angles()
    scale = 0.75 ** np.arange(n_joints)
    if motion.kind == "sweep":
        return t_s, a[:, None] * scale
    phase = 2.0 * np.pi * t_s[:, None] / motion.period_s + np.arange(n_joints) * np.pi / 2
    return t_s, motion.amplitude_deg * scale * np.sin(phase)


def chain_sequence(
    motion: Motion, joints: list[InstrumentGeometry], scene: str | SceneSpec = "near", seed: int = 0,
    occlude: dict[int, tuple[float, float]] | None = None, oblique_deg: float = 22.0, azimuth_deg: float = 30.0,
) -> Iterator[tuple[float, ChainFrame]]:
    """Frames of a chain of joints (``render_chain``) moving as ``chain_angles``, seen by a fixed camera aimed at
    the chain's middle (from farther away: the scene's distance times (joints + 1) / 2)."""
    spec = SCENES[scene] if isinstance(scene, str) else scene
    rng = np.random.default_rng(seed)
    cam = sim_camera(spec.width, spec.height)
    n = len(joints)
    dist = float(np.mean(spec.distance_mm)) * (n + 1) / 2
    cam_T_base = look_at(dist, oblique_deg, azimuth_deg, 0.0, (n * joints[0].spacing_mm / 2, 0.0, 0.0))
    t_s, angles = chain_angles(motion, n)
    for t, a in zip(t_s, angles, strict=True):
        hidden = [i for i, (t0, t1) in (occlude or {}).items() if t0 <= t < t1]
        yield float(t), render_chain(cam, joints, cam_T_base, a, spec.imaging, rng, occlude=hidden)
