"""Ray-cast renderer of the two-marker instrument (optionally with extra markers on its links, or a chain of
joints in series), with exact ground truth.

Conventions: millimetres, degrees in public parameters, 4x4 float64 transforms ``a_T_b`` (frame b -> a).
The world frame is the proximal marker frame (OpenCV IPPE_SQUARE marker frame: x right, y up, z out of
the marker face towards the camera). Image geometry follows ``cv2.projectPoints`` exactly: every
subsample ray is the ``cv2.undistortPoints`` inverse of its distorted pixel position. The lens blurs the
platforms' light before the pixels integrate it (on the subsamples), as a camera's optics do; blurring the
pixels' values instead would make a sharp edge's profile depend on where the edge falls within its pixels.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..geometry import apply_transform
from ..markers.pose import marker_object_points
from .instrument import (
    InstrumentGeometry,
    marker_poses,
    prox_T_dist,
    with_extras,
)

__all__ = [
    "Imaging",
    "SimFrame",
    "ChainFrame",
    "render",
    "render_chain",
]

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
_TILE = 32  # px; unit of the cached undistorted-ray tiles
_CACHE_BYTES = 256 * 2**20


@dataclass(frozen=True)
class Imaging:
    blur_px: float = 0.6  # Gaussian sigma, px (0 = off)
    noise_sigma: float = 2.0  # additive Gaussian noise, grey levels
    jpeg_quality: int | None = None  # None = no JPEG round trip
    supersample: int = 4  # n x n subsamples per pixel, box filter
    color: bool = False  # True: return BGR (3 identical channels)
    black_level: float = 20.0  # grey level of texture value 0
    white_level: float = 230.0  # grey level of texture value 255 (and of the platform margin)
    back_level: float = 70.0  # platform seen from behind
    background_level: float = 90.0
    background_texture: float = 12.0  # amplitude of the low-frequency background texture
    background_seed: int = 0  # the background is a fixed (cached) function of this seed
    links: bool = True  # draw the instrument links as grey bodies behind the platforms
    illumination_gradient: float = 0.0  # relative gain change across the image (0 = flat)
    illumination_angle_deg: float = 0.0  # direction of the gain increase (0 = +u, 90 = +v)
    occluder_level: float = 110.0  # grey level of an occluding blob
    # A light beside the lens (endoscope): its beam is brightest where its axis meets the image, at
    # light_centre (fractions of the image size from the image centre), and falls off as
    # (1 + a r^2)^-2 (cos^4-like), ``falloff`` times darker at the image corner farthest from it (1 = even).
    falloff: float = 1.0
    light_centre: tuple[float, float] = (0.12, -0.1)
    # Soft specular highlights on the glossy (laminated) platforms, added to the light they reflect
    # diffusely: highlight_level grey levels at the centre (0 = none), highlight_fwhm_mm wide on the
    # platform. Each platform is a shallow dome of radius highlight_dome_mm, so the highlight sits where its
    # normal bisects the directions to the camera and to the light (at light_mm in the camera frame) and
    # moves with the view.
    highlight_level: float = 0.0
    highlight_fwhm_mm: float = 6.5
    highlight_dome_mm: float = 12.0
    light_mm: tuple[float, float, float] = (6.0, 0.0, 0.0)
    # Hard scenes (all off by default). A smear across the marker smear_marker (an id; None = none): a band
    # smear_width_mm wide through the marker's centre (offset smear_offset_mm along its normal), at
    # smear_angle_deg from the marker's x axis, of grey level smear_level blended with opacity smear_opacity
    # (0 = off) and soft edges (Gaussian smear_blur_px).
    smear_marker: int | None = None
    smear_width_mm: float = 3.0
    smear_opacity: float = 0.0
    smear_angle_deg: float = 60.0
    smear_offset_mm: float = 0.0
    smear_blur_px: float = 1.5
    smear_level: float = 120.0
    # The plasma plume: a bright glow (Gaussian, 1-sigma plume_radius_mm at its distance) centred
    # plume_offset_mm from the distal link's tip (distal marker frame), plume_level grey levels at its centre
    # (0 = off; added light, it saturates), its brightness flickering frame to frame by the relative 1-sigma
    # plume_flicker (drawn from the frame's rng).
    plume_level: float = 0.0
    plume_radius_mm: float = 4.0
    plume_offset_mm: tuple[float, float, float] = (4.0, 0.0, 0.0)
    plume_flicker: float = 0.3
    # Specular glare: a disc glare_radius_mm in radius on the marker glare_marker, centred glare_offset_mm
    # (x, y) from its centre in its plane, adding glare_level grey levels (0 = off; 255 saturates it), its
    # rim soft (Gaussian glare_blur_px).
    glare_marker: int | None = None
    glare_radius_mm: float = 2.5
    glare_offset_mm: tuple[float, float] = (1.5, 1.5)
    glare_level: float = 0.0
    glare_blur_px: float = 1.0
    # Motion blur: the frame is the average of motion_samples renders at the angles the joint passes through
    # during the exposure (exposure_s, 0 = off), at the joint's rate given to render().
    exposure_s: float = 0.0
    motion_samples: int = 7
    # A real camera's image chain (all off by default), in the order a camera applies it after the lens: the
    # lens's vignetting (``vignetting``: the relative loss of light at the image corner, cos^4-like) and its
    # blur growing towards the corners (``field_blur_px``: the blur's sigma added in quadrature at the corner,
    # growing with the squared distance from the centre); on the sensor, signal-dependent noise
    # (``shot_noise``: variance per grey level of signal, added to ``noise_sigma``^2) on a Bayer mosaic
    # (``bayer``: RGGB photosites of ``bayer_gains`` each, demosaiced by OpenCV, white-balanced back, then
    # taken to grey as the camera's luma); the camera's denoising (``denoise``: a bilateral filter's grey-level
    # sigma, 0 = off) and sharpening (an unsharp mask: ``sharpen_amount`` times the difference to a Gaussian of
    # ``sharpen_radius_px``, 0 = off: edges overshoot); then the JPEG round trip of a colour camera (with
    # ``bayer``: 4:2:0 chroma, the luma decoded).
    vignetting: float = 0.0
    field_blur_px: float = 0.0
    shot_noise: float = 0.0
    bayer: bool = False
    bayer_gains: tuple[float, float, float] = (0.55, 1.0, 0.75)  # R, G, B photosites' response to white
    denoise: float = 0.0
    sharpen_amount: float = 0.0
    sharpen_radius_px: float = 1.0


@dataclass(frozen=True)
class SimFrame:
    image: np.ndarray  # uint8 (H, W) or (H, W, 3)
    angle_deg: float  # true joint angle
    cam_T_prox: np.ndarray  # (4, 4)
    cam_T_dist: np.ndarray  # (4, 4)
    corners_px: dict[int, np.ndarray]  # marker id -> (4, 2) true corners (distorted image), IPPE order
    visible: dict[int, bool]  # marker id -> all corners inside the image, facing, not occluded
    cam_T_markers: dict[int, np.ndarray] = field(default_factory=dict)  # marker id -> (4, 4) marker pose


@dataclass(frozen=True)
class ChainFrame:
    """A frame of a chain of joints in series (see ``render_chain``): link k's primary marker pose is
    ``cam_T_links[k]``; joint k connects links k and k + 1 at the true angle ``angles_deg[k]``."""

    image: np.ndarray  # uint8 (H, W) or (H, W, 3)
    angles_deg: tuple[float, ...]  # true joint angles, one per joint
    cam_T_links: tuple[np.ndarray, ...]  # (4, 4) primary marker pose of each link, len(angles_deg) + 1
    corners_px: dict[int, np.ndarray]  # marker id -> (4, 2) true corners (distorted image), IPPE order
    visible: dict[int, bool]  # marker id -> all corners inside the image, facing, not occluded
    cam_T_markers: dict[int, np.ndarray]  # marker id -> (4, 4) marker pose


# ------------------------------------------------------------------------------------------ cached pieces
@lru_cache(maxsize=64)
def _texture(dictionary: int, marker_id: int) -> np.ndarray:
    """Marker texture with one texel per cell (pixel-exact generateImageMarker output)."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    cells = d.markerSize + 2
    tex = cv2.aruco.generateImageMarker(d, marker_id, cells).astype(np.float64) / 255.0
    tex.setflags(write=False)
    return tex


@lru_cache(maxsize=8)
def _background(width: int, height: int, level: float, amplitude: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((height, width), level, dtype=np.float32)
    for cells, amp in ((4, 1.0), (9, 0.5)):
        coarse = rng.normal(size=(cells, max(2, round(cells * width / height)))).astype(np.float32)
        img += amplitude * amp * cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    img.setflags(write=False)
    return img


class _RayTiles:
    """LRU cache of undistorted normalized subsample rays, per camera, in _TILE x _TILE pixel tiles."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.used = 0
        self.tiles: OrderedDict[tuple, np.ndarray] = OrderedDict()

    def tile(self, camera: CameraModel, ss: int, ty: int, tx: int) -> np.ndarray:
        key = (camera.key, ss, ty, tx)
        hit = self.tiles.get(key)
        if hit is not None:
            self.tiles.move_to_end(key)
            return hit
        y0, x0 = ty * _TILE, tx * _TILE
        h, w = min(_TILE, camera.height - y0), min(_TILE, camera.width - x0)
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        us = (x0 + np.arange(w)[:, None] + sub).ravel()
        vs = (y0 + np.arange(h)[:, None] + sub).ravel()
        uv = np.stack(np.broadcast_arrays(us[None, :], vs[:, None]), axis=-1).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(uv, camera.K, camera.dist, None, None, None, _CRITERIA)
        rays = rays.reshape(h * ss, w * ss, 2)
        rays.setflags(write=False)
        self.tiles[key] = rays
        self.used += rays.nbytes
        while self.used > self.budget and len(self.tiles) > 1:
            self.used -= self.tiles.popitem(last=False)[1].nbytes
        return rays

    def region(self, camera: CameraModel, ss: int, ty: range, tx: range) -> np.ndarray:
        return np.concatenate(
            [np.concatenate([self.tile(camera, ss, j, i) for i in tx], axis=1) for j in ty], axis=0
        )


_RAYS = _RayTiles(_CACHE_BYTES)


# ---------------------------------------------------------------------------------------------- ray cast
def _plane_hit(
    cam_T_m: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameter t (hit = t * d) and marker-frame (x, y) of rays d through the camera centre."""
    R, c = cam_T_m[:3, :3], cam_T_m[:3, 3]
    n, ex, ey = R[:, 2], R[:, 0], R[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (c @ n) / (dx * n[0] + dy * n[1] + dz * n[2])
    lx = t * (dx * ex[0] + dy * ex[1] + dz * ex[2]) - c @ ex
    ly = t * (dx * ey[0] + dy * ey[1] + dz * ey[2]) - c @ ey
    return t, lx, ly


def _highlight_centre(cam_T_m: np.ndarray, im: Imaging) -> np.ndarray:
    """Marker-frame (x, y) of the specular highlight on a platform domed with radius highlight_dome_mm: the
    point whose normal is the half vector of the directions to the camera and to the light."""
    R, c = cam_T_m[:3, :3], cam_T_m[:3, 3]
    to_cam = R.T @ -c
    to_light = R.T @ (np.asarray(im.light_mm, dtype=np.float64) - c)
    h = to_cam / np.linalg.norm(to_cam) + to_light / np.linalg.norm(to_light)
    return im.highlight_dome_mm * h[:2] / np.linalg.norm(h)


def _cast(
    rays: np.ndarray, planes: list[tuple[np.ndarray, np.ndarray]], geom: InstrumentGeometry, im: Imaging
) -> tuple[np.ndarray, np.ndarray | None]:
    """Diffuse grey level per subsample ray (NaN where no platform is hit) and the specular light added on
    the platforms' faces (None without highlights)."""
    x, y = rays[..., 0], rays[..., 1]
    depth = np.full(x.shape, np.inf)
    value = np.full(x.shape, np.nan)
    spec = np.zeros(x.shape) if im.highlight_level > 0 else None
    hp, sm, s = geom.platform_mm / 2.0, geom.marker_mm / 2.0, geom.marker_mm
    for cam_T_m, tex in planes:
        t, lx, ly = _plane_hit(cam_T_m, x, y, 1.0)
        hit = (t > 0) & (np.abs(lx) <= hp) & (np.abs(ly) <= hp) & (t < depth)
        if not hit.any():
            continue
        depth[hit] = t[hit]
        if spec is not None:
            spec[hit] = 0.0
        if cam_T_m[:3, 3] @ cam_T_m[:3, 2] >= 0:  # camera behind the marker face
            value[hit] = im.back_level
            continue
        hx, hy = lx[hit], ly[hit]
        n = tex.shape[0]
        u = np.clip(np.floor((hx + sm) / s * n).astype(np.intp), 0, n - 1)
        v = np.clip(np.floor((sm - hy) / s * n).astype(np.intp), 0, n - 1)
        inside = (np.abs(hx) < sm) & (np.abs(hy) < sm)
        texel = np.where(inside, tex[v, u], 1.0)
        value[hit] = im.black_level + (im.white_level - im.black_level) * texel
        if spec is not None:
            cx, cy = _highlight_centre(cam_T_m, im)
            d2 = (hx - cx) ** 2 + (hy - cy) ** 2
            spec[hit] = im.highlight_level * np.exp(-4.0 * math.log(2.0) * d2 / im.highlight_fwhm_mm**2)
    return value, spec


def _light_gain(width: int, height: int, im: Imaging) -> np.ndarray | None:
    """Relative irradiance per pixel (None when even): the linear gradient times the light's fall-off."""
    gain = None
    if im.illumination_gradient:
        a = math.radians(im.illumination_angle_deg)
        u = (np.arange(width, dtype=np.float32) - width / 2) / max(width, height)
        v = (np.arange(height, dtype=np.float32) - height / 2) / max(width, height)
        gain = 1.0 + im.illumination_gradient * (u[None, :] * math.cos(a) + v[:, None] * math.sin(a))
    if im.falloff != 1.0:
        if im.falloff < 1.0:
            raise ValueError(f"falloff is how many times darker the far corner is (>= 1), got {im.falloff}")
        cx = (width - 1) / 2 + im.light_centre[0] * width
        cy = (height - 1) / 2 + im.light_centre[1] * height
        r2_max = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, width - 1) for y in (0, height - 1))
        a2 = (math.sqrt(im.falloff) - 1.0) / r2_max
        u = (np.arange(width, dtype=np.float32) - cx) ** 2
        v = (np.arange(height, dtype=np.float32) - cy) ** 2
        fall = (1.0 + a2 * (u[None, :] + v[:, None])) ** -2
        gain = fall if gain is None else gain * fall
    return gain


def _radius2(width: int, height: int) -> np.ndarray:
    """Squared distance of each pixel from the image centre, relative to the corner's (0 at the centre, 1 at the
    corners), float32 (H, W)."""
    u = (np.arange(width, dtype=np.float32) - (width - 1) / 2) ** 2
    v = (np.arange(height, dtype=np.float32) - (height - 1) / 2) ** 2
    return (u[None, :] + v[:, None]) / float(u.max() + v.max())


def _vignette(width: int, height: int, loss: float) -> np.ndarray:
    """The lens's relative transmission (H, W): 1 at the centre, 1 - ``loss`` at the corners, (1 + a r^2)^-2."""
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"vignetting is the relative loss of light at the corner, in [0, 1), got {loss}")
    a = (1.0 - loss) ** -0.5 - 1.0
    return (1.0 + a * _radius2(width, height)) ** -2


def _field_blur(img: np.ndarray, blur_px: float, field_px: float) -> np.ndarray:
    """The image blurred more towards the corners: sigma^2 grows by ``field_px``^2 times the squared relative
    distance from the centre (the lens's blur ``blur_px`` is already in ``img``), blended from the image and
    its blur at the corner."""
    corner = cv2.GaussianBlur(img, (0, 0), field_px)
    w = _radius2(img.shape[1], img.shape[0])
    return img * (1.0 - w) + corner * w


def _sensor_noise(img: np.ndarray, im: Imaging, rng: np.random.Generator) -> np.ndarray:
    """The sensor's noise (grey levels): read noise ``noise_sigma`` and shot noise, variance ``shot_noise`` per
    grey level of signal."""
    if im.shot_noise == 0:
        return rng.normal(0.0, im.noise_sigma, img.shape).astype(np.float32)
    var = np.float32(im.noise_sigma**2) + np.float32(im.shot_noise) * np.maximum(img, 0.0)
    return (rng.standard_normal(img.shape).astype(np.float32) * np.sqrt(var)).astype(np.float32)


def _processed(img: np.ndarray, im: Imaging) -> np.ndarray:
    """The camera's processing of its grey (luma) image, float32: denoising, then sharpening."""
    if im.denoise > 0:
        img = cv2.bilateralFilter(np.clip(img, 0, 255).astype(np.float32), 5, float(im.denoise), 1.5)
    if im.sharpen_amount > 0:
        img = img + np.float32(im.sharpen_amount) * (img - cv2.GaussianBlur(img, (0, 0), im.sharpen_radius_px))
    return img


def _camera_chain(img: np.ndarray, im: Imaging, rng: np.random.Generator) -> np.ndarray:
    """A colour camera's chain on the scene's grey light ``img`` (float32): an RGGB mosaic (each photosite
    ``bayer_gains`` of the light, its own noise), demosaiced, white-balanced, its luma processed
    (``_processed``); BGR uint8 (H, W, 3)."""
    h, w = img.shape
    r, g, b = (np.float32(v) for v in im.bayer_gains)
    gain = np.empty((h, w), np.float32)
    gain[0::2, 0::2], gain[0::2, 1::2], gain[1::2, 0::2], gain[1::2, 1::2] = r, g, g, b
    mosaic = img * gain
    if im.noise_sigma > 0 or im.shot_noise > 0:
        mosaic += _sensor_noise(mosaic, im, rng)
    raw = np.clip(np.rint(mosaic), 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR).astype(np.float32)
    bgr /= np.array([b, g, r], np.float32)
    ycc = cv2.cvtColor(np.clip(np.rint(bgr), 0, 255).astype(np.uint8), cv2.COLOR_BGR2YCrCb).astype(np.float32)
    ycc[..., 0] = _processed(ycc[..., 0], im)  # a camera denoises and sharpens its luma
    return cv2.cvtColor(np.clip(np.rint(ycc), 0, 255).astype(np.uint8), cv2.COLOR_YCrCb2BGR)


def _outline(geom: InstrumentGeometry, per_edge: int = 8) -> np.ndarray:
    c = marker_object_points(geom.platform_mm)
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate([c[i] + s * (c[(i + 1) % 4] - c[i]) for i in range(4)])


def _draw_links(
    img: np.ndarray, camera: CameraModel, geom: InstrumentGeometry, bodies: Sequence[tuple[str, np.ndarray]]
) -> None:
    """Draw the links as grey bodies, in order: each (style, cam_T_marker) is a "prox" body (a long shaft
    behind the marker, towards -x) or a "dist" body (a short tip, towards +x) under its primary marker."""
    hp = geom.platform_mm / 2.0
    shapes = {
        "prox": (np.array([[-hp - 60, -0.35], [hp, -0.35], [hp, 0.35], [-hp - 60, 0.35]]), 75.0),
        "dist": (np.array([[-hp, -0.3], [hp + 8, -0.2], [hp + 14, 0.0], [hp + 8, 0.2], [-hp, 0.3]]), 120.0),
    }
    for name, cam_T_m in bodies:
        poly, level = shapes[name]
        pts = np.column_stack([poly[:, 0], poly[:, 1] * geom.platform_mm, np.full(len(poly), -1.5)])
        pc = apply_transform(cam_T_m, pts)
        if (pc[:, 2] <= 1.0).any():
            continue
        uv = camera.project(pc)
        if not np.isfinite(uv).all() or np.abs(uv).max() > 1e5:
            continue
        cv2.fillPoly(img, [np.round(uv * 16).astype(np.int32)], level, cv2.LINE_AA, shift=4)


def _corner_occluded(pts_cam: np.ndarray, cam_T_other: np.ndarray, half: float) -> np.ndarray:
    t, lx, ly = _plane_hit(cam_T_other, pts_cam[:, 0], pts_cam[:, 1], pts_cam[:, 2])
    return (t > 0) & (t < 1.0 - 1e-9) & (np.abs(lx) <= half) & (np.abs(ly) <= half)


# ------------------------------------------------------------------------------------------------ render
def _bodies(geom: InstrumentGeometry, poses: dict[int, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """The two links' bodies (see ``_draw_links``) under the proximal and distal markers."""
    return [("prox", poses[geom.proximal_id]), ("dist", poses[geom.distal_id])]


def _raycast_box(
    camera: CameraModel, geom: InstrumentGeometry, poses: dict[int, np.ndarray]
) -> tuple[int, int, int, int]:
    """Pixel box (x0, y0, x1, y1, inclusive) holding the projections of all platforms (empty when x1 < x0):
    the whole image when a platform crosses the camera plane; a platform wholly behind the camera adds
    nothing."""
    W, H = camera.width, camera.height
    outline = _outline(geom)
    front = []
    for T in poses.values():
        pc = apply_transform(T, outline)
        if (pc[:, 2] > 1e-6).all():
            front.append(pc)
        elif (pc[:, 2] > 0).any():
            return 0, 0, W - 1, H - 1
    if not front:
        return 0, 0, -1, -1
    uv = camera.project(np.concatenate(front))
    lo = np.floor(uv.min(axis=0)) - 3
    hi = np.ceil(uv.max(axis=0)) + 3
    return int(max(lo[0], 0)), int(max(lo[1], 0)), int(min(hi[0], W - 1)), int(min(hi[1], H - 1))


class _Light(NamedTuple):
    """The scene's light per pixel (float32): the diffuse light ``img`` (before the light's fall-off), the
    specular light on the platforms ``spec`` (None without highlights), and what the lens's blur of the
    platforms' light adds beyond blurring the pixels (``_optics``) to each (None without blur)."""

    img: np.ndarray
    spec: np.ndarray | None
    optics: np.ndarray | None
    optics_spec: np.ndarray | None


def _radiance(
    camera: CameraModel,
    geom: InstrumentGeometry,
    poses: dict[int, np.ndarray],
    bodies: Sequence[tuple[str, np.ndarray]],
    imaging: Imaging,
) -> _Light:
    """The diffuse and specular light of the scene per pixel (see ``_Light``). ``poses``: marker id ->
    cam_T_marker of every marker drawn (``geom`` gives their size, platform and dictionary); ``bodies``: the
    link bodies (see ``_draw_links``)."""
    W, H, ss = camera.width, camera.height, int(imaging.supersample)
    optics = optics_spec = None
    img = _background(
        W, H, imaging.background_level, imaging.background_texture, imaging.background_seed
    ).copy()
    spec = None  # specular light, added after the diffuse light's fall-off
    if imaging.links:
        _draw_links(img, camera, geom, bodies)

    # Ray-cast the platforms inside the (tile-aligned) bounding box of their projections.
    x0, y0, x1, y1 = _raycast_box(camera, geom, poses)
    if x1 >= x0 and y1 >= y0:
        ty, tx = range(y0 // _TILE, y1 // _TILE + 1), range(x0 // _TILE, x1 // _TILE + 1)
        rays = _RAYS.region(camera, ss, ty, tx)
        planes = [(T, _texture(geom.dictionary, marker_id)) for marker_id, T in poses.items()]
        val, spec_ss = _cast(rays, planes, geom, imaging)
        py0, px0 = ty.start * _TILE, tx.start * _TILE
        h, w = val.shape[0] // ss, val.shape[1] // ss
        bg = img[py0 : py0 + h, px0 : px0 + w].astype(np.float64)
        val = val.reshape(h, ss, w, ss)
        val = np.where(np.isnan(val), bg[:, None, :, None], val)
        img[py0 : py0 + h, px0 : px0 + w] = val.mean(axis=(1, 3))
        if spec_ss is not None:
            spec = np.zeros_like(img)
            spec[py0 : py0 + h, px0 : px0 + w] = spec_ss.reshape(h, ss, w, ss).mean(axis=(1, 3))
        if imaging.blur_px > 0 and ss > 1:
            optics = _optics((val - bg[:, None, :, None]).reshape(h * ss, w * ss), ss, imaging.blur_px,
                             (px0, py0), (W, H))
            if spec_ss is not None:
                optics_spec = _optics(spec_ss.reshape(h * ss, w * ss), ss, imaging.blur_px, (px0, py0), (W, H))
    return _Light(img, spec, optics, optics_spec)


def _optics(light_ss: np.ndarray, ss: int, blur_px: float, origin: tuple[int, int], size: tuple[int, int]
            ) -> np.ndarray:
    """The lens's blur of the light of a supersampled region (``ss`` samples a pixel, its top-left pixel
    ``origin`` in an image of ``size`` (W, H); zero at its border), less the blur of its pixels' values: a
    full image (float32) to add to the blurred image. The lens blurs the light before the pixels integrate
    it, and a sharp edge's pixels differ from those blurred after the integration by up to 15 grey levels,
    depending on where the edge falls within them. Up to 1 px of the blur is applied on the subsamples, the
    rest on the pixels (the light is smooth enough by then)."""
    h, w = light_ss.shape[0] // ss, light_ss.shape[1] // ss
    fine = min(blur_px, 1.0)
    rest = math.sqrt(max(blur_px**2 - fine**2, 0.0))
    src = light_ss.astype(np.float32)
    lens = cv2.GaussianBlur(src, (0, 0), fine * ss, borderType=cv2.BORDER_CONSTANT)
    pad = int(math.ceil(4.0 * blur_px)) + 2
    both = np.zeros((2, h + 2 * pad, w + 2 * pad), np.float32)
    both[0, pad : pad + h, pad : pad + w] = cv2.resize(lens, (w, h), interpolation=cv2.INTER_AREA)
    both[1, pad : pad + h, pad : pad + w] = cv2.resize(src, (w, h), interpolation=cv2.INTER_AREA)
    if rest > 0:
        both[0] = cv2.GaussianBlur(both[0], (0, 0), rest, borderType=cv2.BORDER_CONSTANT)
    both[1] = cv2.GaussianBlur(both[1], (0, 0), blur_px, borderType=cv2.BORDER_CONSTANT)
    W, H = size
    out = np.zeros((H, W), np.float32)
    x0, y0 = origin[0] - pad, origin[1] - pad
    cx0, cy0 = max(x0, 0), max(y0, 0)
    cx1, cy1 = min(x0 + w + 2 * pad, W), min(y0 + h + 2 * pad, H)
    out[cy0:cy1, cx0:cx1] = (both[0] - both[1])[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    return out


def _motion_radiance(
    camera: CameraModel, geom: InstrumentGeometry, cam_T_prox: np.ndarray, angle_deg: float, imaging: Imaging,
    rate_deg_s: float,
) -> _Light:
    """The scene's light integrated over the exposure: the mean of ``motion_samples`` renders at the angles the
    joint passes through at ``rate_deg_s`` (the exposure centred on the frame's time); one render without
    motion blur."""
    n = int(imaging.motion_samples)
    if imaging.exposure_s <= 0 or rate_deg_s == 0 or n <= 1:
        poses = marker_poses(geom, cam_T_prox, angle_deg)
        return _radiance(camera, geom, poses, _bodies(geom, poses), imaging)
    total: list[np.ndarray | None] = [None] * 4
    for k in range(n):
        a = angle_deg + rate_deg_s * imaging.exposure_s * ((k + 0.5) / n - 0.5)
        poses = marker_poses(geom, cam_T_prox, a)  # the distal marker and its extras move with the joint
        light = _radiance(camera, geom, poses, _bodies(geom, poses), imaging)
        for j, part in enumerate(light):
            if part is not None:
                prev = total[j]
                total[j] = part if prev is None else prev + part
    img, spec, optics, optics_spec = (None if t is None else t / n for t in total)
    assert img is not None
    return _Light(img, spec, optics, optics_spec)


def _marker_mask(
    camera: CameraModel, cam_T_m: np.ndarray, polygon_mm: np.ndarray, blur_px: float
) -> np.ndarray | None:
    """Anti-aliased coverage (0..1, float32) of a convex polygon given in a marker's plane (x, y, mm), softened
    by a Gaussian of ``blur_px``; None when it is behind the camera or the marker faces away."""
    pts = apply_transform(cam_T_m, np.column_stack([polygon_mm, np.zeros(len(polygon_mm))]))
    if (pts[:, 2] <= 1.0).any() or cam_T_m[:3, 3] @ cam_T_m[:3, 2] >= 0:
        return None
    uv = camera.project(pts)
    if not np.isfinite(uv).all() or np.abs(uv).max() > 1e5:
        return None
    mask = np.zeros((camera.height, camera.width), np.float32)
    cv2.fillConvexPoly(mask, np.round(uv * 16).astype(np.int32), 1.0, cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), blur_px) if blur_px > 0 else mask


def _smear(img: np.ndarray, camera: CameraModel, geom: InstrumentGeometry, cam_T_m: np.ndarray,
           im: Imaging) -> np.ndarray | None:
    """Blend the smear's band (clipped to the marker's platform) into ``img`` in place; returns how much of
    the light behind it the smear hides per pixel (None: nothing)."""
    a = math.radians(im.smear_angle_deg)
    d, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    half_len, half_w = geom.platform_mm, im.smear_width_mm / 2.0
    c = n * im.smear_offset_mm
    band = np.array([c - d * half_len - n * half_w, c + d * half_len - n * half_w,
                     c + d * half_len + n * half_w, c - d * half_len + n * half_w])
    mask = _marker_mask(camera, cam_T_m, band, 0.0)
    platform = _marker_mask(camera, cam_T_m, marker_object_points(geom.platform_mm)[:, :2], 0.0)
    if mask is None or platform is None:
        return None
    mask *= platform
    if im.smear_blur_px > 0:
        mask = cv2.GaussianBlur(mask, (0, 0), im.smear_blur_px)
    cover = np.float32(im.smear_opacity) * mask
    img += cover * (np.float32(im.smear_level) - img)
    return cover


def _glare(camera: CameraModel, cam_T_m: np.ndarray, im: Imaging) -> np.ndarray | None:
    """The glare's light per pixel (float32) or None."""
    phi = np.linspace(0.0, 2.0 * math.pi, 32, endpoint=False)
    disc = np.asarray(im.glare_offset_mm, np.float64) + im.glare_radius_mm * np.column_stack(
        [np.cos(phi), np.sin(phi)])
    mask = _marker_mask(camera, cam_T_m, disc, im.glare_blur_px)
    return None if mask is None else np.float32(im.glare_level) * mask


def _plume(camera: CameraModel, geom: InstrumentGeometry, cam_T_dist: np.ndarray, im: Imaging,
           rng: np.random.Generator) -> np.ndarray | None:
    """The plume's glow per pixel (float32), its brightness drawn for this frame, or None."""
    level = im.plume_level * max(0.0, 1.0 + im.plume_flicker * float(rng.normal()))
    tip = np.array([geom.platform_mm / 2.0 + 14.0, 0.0, -1.5]) + np.asarray(im.plume_offset_mm, np.float64)
    pc = apply_transform(cam_T_dist, tip[None, :])
    if pc[0, 2] <= 1.0 or level <= 0:
        return None
    (u, v), = camera.project(pc)
    sigma_px = camera.K[0, 0] * im.plume_radius_mm / pc[0, 2]
    du = (np.arange(camera.width, dtype=np.float32) - np.float32(u)) ** 2
    dv = (np.arange(camera.height, dtype=np.float32) - np.float32(v)) ** 2
    return np.float32(level) * np.exp(-(du[None, :] + dv[:, None]) / np.float32(2.0 * sigma_px**2))


def _ground_truth(
    camera: CameraModel,
    geom: InstrumentGeometry,
    poses: dict[int, np.ndarray],
    img: np.ndarray,
    imaging: Imaging,
    occlude: Sequence[int],
    seen: np.ndarray | None = None,
) -> tuple[dict[int, np.ndarray], dict[int, bool]]:
    """True corners and visibility of every marker in ``poses`` (marker id -> cam_T_marker); draws the
    occluding blobs of the ids in ``occlude`` into ``img`` in place (and 0, where they hide the scene, into
    ``seen``). Visible: all corners in front of the
    camera and inside the image, the face towards the camera, no corner behind any other platform, and not
    occluded."""
    W, H = camera.width, camera.height
    corners: dict[int, np.ndarray] = {}
    visible: dict[int, bool] = {}
    mc = marker_object_points(geom.marker_mm)
    for marker_id, T in poses.items():
        pts = apply_transform(T, mc)
        uvc = camera.project(pts)
        corners[marker_id] = uvc
        inside = (uvc[:, 0] >= 0) & (uvc[:, 0] <= W - 1) & (uvc[:, 1] >= 0) & (uvc[:, 1] <= H - 1)
        facing = T[:3, 3] @ T[:3, 2] < 0
        hidden = any(
            _corner_occluded(pts, other, geom.platform_mm / 2.0).any()
            for other_id, other in poses.items()
            if other_id != marker_id
        )
        visible[marker_id] = bool(
            (pts[:, 2] > 0).all() and inside.all() and facing and not hidden and marker_id not in occlude
        )
        if marker_id in occlude:
            blob = apply_transform(T, marker_object_points(geom.platform_mm) * 1.15)
            if (blob[:, 2] > 0).all():
                poly = np.round(camera.project(blob) * 16).astype(np.int32)
                cv2.fillConvexPoly(img, poly, imaging.occluder_level, cv2.LINE_AA, shift=4)
                if seen is not None:
                    cv2.fillConvexPoly(seen, poly, 0.0, cv2.LINE_AA, shift=4)
    return corners, visible


def _expose(
    light: _Light,
    seen: np.ndarray | None,
    camera: CameraModel,
    geom: InstrumentGeometry,
    poses: dict[int, np.ndarray],
    cam_T_tip: np.ndarray,
    imaging: Imaging,
    rng: np.random.Generator,
) -> np.ndarray:
    """The image the camera delivers (uint8) from the scene's light (``light.img`` modified): the smear and
    glare on the markers of ``poses`` (by id), the plume at the tip of the link whose primary marker pose is
    ``cam_T_tip``, then the imaging chain. ``seen``: where the light of the scene is not hidden by an
    occluder (1) or hidden (0), None when all is seen."""
    W, H = camera.width, camera.height
    img, spec = light.img, light.spec
    if imaging.smear_opacity > 0 and imaging.smear_marker in poses:
        cover = _smear(img, camera, geom, poses[imaging.smear_marker], imaging)
        if cover is not None and light.optics is not None:
            seen = (1.0 - cover) if seen is None else seen * (1.0 - cover)

    # Imaging chain: illumination (diffuse light times the light's fall-off, plus specular highlights, glare
    # and the plume's glow) -> optics blur -> sensor noise -> saturation and quantization -> JPEG. The sensor
    # saturates at the top of the ADC range, so light beyond it (a highlight on the white margin) reads 255,
    # noise or not.
    gain = _light_gain(W, H, imaging)
    if gain is not None:
        img *= gain
    if spec is not None:
        img += spec
    if imaging.glare_level > 0 and imaging.glare_marker in poses:
        glare = _glare(camera, poses[imaging.glare_marker], imaging)
        if glare is not None:
            img += glare
    if imaging.plume_level > 0:
        glow = _plume(camera, geom, cam_T_tip, imaging, rng)
        if glow is not None:
            img += glow
    if imaging.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), imaging.blur_px)
        # the lens blurs the platforms' light before the pixels integrate it (the sharp edges' pixels differ)
        lens = light.optics_spec
        if light.optics is not None:
            lens = light.optics * gain if gain is not None else light.optics
            if light.optics_spec is not None:
                lens = lens + light.optics_spec
        if lens is not None:
            img += lens if seen is None else lens * cv2.GaussianBlur(seen, (0, 0), imaging.blur_px)
    if imaging.field_blur_px > 0:
        img = _field_blur(img, imaging.blur_px, imaging.field_blur_px)
    if imaging.vignetting > 0:
        img *= _vignette(W, H, imaging.vignetting)
    if imaging.bayer:
        out = _camera_chain(img, imaging, rng)  # colour: the JPEG subsamples its chroma 4:2:0
    else:
        if imaging.noise_sigma > 0 or imaging.shot_noise > 0:
            img += _sensor_noise(img, imaging, rng)
        img = _processed(img, imaging)
        out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if imaging.jpeg_quality is not None:
        params = [cv2.IMWRITE_JPEG_QUALITY, int(imaging.jpeg_quality)]
        if out.ndim == 3:
            params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420]
        ok, buf = cv2.imencode(".jpg", out, params)
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    elif out.ndim == 3:
        out = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)
    if imaging.color:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
    return out


def render(
    camera: CameraModel,
    geom: InstrumentGeometry,
    cam_T_prox: np.ndarray,
    angle_deg: float,
    imaging: Imaging,
    rng: np.random.Generator,
    occlude: Sequence[int] = (),
    rate_deg_s: float = 0.0,
) -> SimFrame:
    """Render one frame. occlude: marker ids to hide under an opaque grey blob (e.g. a smear); rate_deg_s: the
    joint's angular rate, which blurs the distal marker (and the distal link's extra markers) over
    ``imaging.exposure_s`` (``angle_deg`` is the angle at the middle of the exposure). The frame's corners,
    visibility and poses cover the extra markers too."""
    cam_T_prox = np.asarray(cam_T_prox, dtype=np.float64)
    poses = marker_poses(geom, cam_T_prox, angle_deg)
    cam_T_dist = poses[geom.distal_id]
    light = _motion_radiance(camera, geom, cam_T_prox, angle_deg, imaging, rate_deg_s)
    seen = np.ones_like(light.img) if occlude and light.optics is not None else None
    corners, visible = _ground_truth(camera, geom, poses, light.img, imaging, occlude, seen)
    out = _expose(light, seen, camera, geom, poses, cam_T_dist, imaging, rng)
    return SimFrame(out, float(angle_deg), cam_T_prox, cam_T_dist, corners, visible, poses)


def render_chain(
    camera: CameraModel,
    joints: Sequence[InstrumentGeometry],
    cam_T_base: np.ndarray,
    angles_deg: Sequence[float],
    imaging: Imaging,
    rng: np.random.Generator,
    occlude: Sequence[int] = (),
) -> ChainFrame:
    """Render one frame of an instrument with ``len(joints)`` joints in series. Joint k connects link k (its
    primary marker ``joints[k].proximal_id``) and link k + 1 (``joints[k].distal_id``), so
    ``joints[k].distal_id`` must be ``joints[k + 1].proximal_id``; all joints share marker_mm, platform_mm and
    dictionary. Link 0's primary marker pose is ``cam_T_base``; link k + 1's is
    ``cam_T_link_k @ prox_T_dist(joints[k], angles_deg[k])``. Each joint's extra markers ride on its proximal
    or distal link. Link 0 is drawn with the proximal body, the other links with the distal one; the plume
    sits at the last link's tip. occlude: marker ids to hide under an opaque grey blob. No motion blur."""
    joints = tuple(joints)
    angles = tuple(float(a) for a in angles_deg)
    if not joints:
        raise ValueError("render_chain needs at least one joint")
    if len(angles) != len(joints):
        raise ValueError(f"{len(joints)} joints need as many angles, got {len(angles)}")
    first = joints[0]
    for k, g in enumerate(joints):
        if (g.marker_mm, g.platform_mm, g.dictionary) != (first.marker_mm, first.platform_mm, first.dictionary):
            raise ValueError(f"joint {k}: marker_mm, platform_mm and dictionary must be those of joint 0")
        if k + 1 < len(joints) and g.distal_id != joints[k + 1].proximal_id:
            raise ValueError(f"joint {k}'s distal_id {g.distal_id} is not joint {k + 1}'s proximal_id "
                             f"{joints[k + 1].proximal_id}: the chain is broken")
    links = [np.asarray(cam_T_base, dtype=np.float64)]
    for g, a in zip(joints, angles, strict=True):
        links.append(links[-1] @ prox_T_dist(g, a))
    poses: dict[int, np.ndarray] = {}
    for k, g in enumerate(joints):
        poses.setdefault(g.proximal_id, links[k])
    poses.setdefault(joints[-1].distal_id, links[-1])
    if len(poses) != len(links):
        raise ValueError(f"the links' marker ids {[g.proximal_id for g in joints] + [joints[-1].distal_id]} "
                         "must be unique")
    for k, g in enumerate(joints):
        for m in g.extra_markers:
            if m.marker_id in poses:
                raise ValueError(f"joint {k}: extra marker id {m.marker_id} is used twice in the chain")
        with_extras(g, poses, links[k], links[k + 1])
    bodies = [("prox" if k == 0 else "dist", T) for k, T in enumerate(links)]
    light = _radiance(camera, first, poses, bodies, imaging)
    seen = np.ones_like(light.img) if occlude and light.optics is not None else None
    corners, visible = _ground_truth(camera, first, poses, light.img, imaging, occlude, seen)
    out = _expose(light, seen, camera, first, poses, links[-1], imaging, rng)
    return ChainFrame(out, angles, tuple(links), corners, visible, poses)


