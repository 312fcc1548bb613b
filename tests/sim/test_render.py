"""Tests of the simulated-instrument renderer (ground-truth exactness, detection, determinism)."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.special import ndtr

from jointvision.camera.model import CameraModel, reference_camera
from jointvision.markers.pose import marker_object_points as marker_corners
from jointvision.sim.instrument import InstrumentGeometry, SimMarker, look_at, marker_poses, prox_T_dist
from jointvision.sim.motion import held_angles, smooth_trajectory
from jointvision.sim.render import ChainFrame, Imaging, SimFrame, render, render_chain
from jointvision.sim.scenes import SIM_DISTORTION, sim_camera

CAM = sim_camera()
GEOM = InstrumentGeometry()
CRISP = Imaging(blur_px=0.0, noise_sigma=0.0, supersample=8)
# 9 mm marker ~60 px wide at 112 mm with fx 748.
POSE = look_at(112.0, 15.0, azimuth_deg=30.0, roll_deg=7.0)


def _detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)


def _detect(image: np.ndarray) -> dict[int, np.ndarray]:
    corners, ids, _ = _detector().detectMarkers(image)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2).astype(np.float64) for c, i in zip(corners, ids.ravel(), strict=True)}


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


@pytest.fixture(scope="module")
def crisp_frame() -> SimFrame:
    return render(CAM, GEOM, POSE, 20.0, CRISP, np.random.default_rng(1))


def test_marker_size_and_visibility(crisp_frame: SimFrame) -> None:
    c = crisp_frame.corners_px[30]
    assert 50 < np.linalg.norm(c[1] - c[0]) < 70
    assert crisp_frame.visible == {30: True, 42: True}
    assert crisp_frame.image.dtype == np.uint8 and crisp_frame.image.shape == (480, 640)


def test_detected_corners_match_truth(crisp_frame: SimFrame) -> None:
    found = _detect(crisp_frame.image)
    assert set(found) == {30, 42}
    for marker_id, det in found.items():
        err = np.linalg.norm(det - crisp_frame.corners_px[marker_id], axis=1)
        assert err.max() < 0.5, (marker_id, err)


def test_texture_orientation(crisp_frame: SimFrame) -> None:
    # Corner 0 (marker top-left, +y side) appears at the image top-left of an upright view.
    frame = render(CAM, GEOM, look_at(112.0, 0.0), 0.0, CRISP, np.random.default_rng(1))
    for c in frame.corners_px.values():
        centre = c.mean(axis=0)
        assert c[0, 0] < centre[0] and c[0, 1] < centre[1]
        assert c[2, 0] > centre[0] and c[2, 1] > centre[1]
    found = _detect(frame.image)
    assert set(found) == {30, 42}
    for marker_id, det in found.items():
        assert np.linalg.norm(det[0] - frame.corners_px[marker_id][0]) < 0.5
    # A mirrored texture does not decode to the same ids.
    assert set(_detect(np.ascontiguousarray(crisp_frame.image[:, ::-1]))) != {30, 42}


def test_prox_T_dist() -> None:
    rest = prox_T_dist(GEOM, 0.0)
    np.testing.assert_allclose(rest, np.array([[1, 0, 0, 16], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    for a in (-50.0, 12.5, 70.0):
        T = prox_T_dist(GEOM, a)
        np.testing.assert_allclose(T[:3, :3], _rot_y(a), atol=1e-12)
        # The hinge line is fixed: the hinge point maps to itself.
        p = np.array([*GEOM.hinge_point_mm, 1.0])
        np.testing.assert_allclose(T @ np.linalg.inv(rest) @ p, p, atol=1e-12)
    off = InstrumentGeometry(mount_error_deg=(1.0, -2.0, 0.5))
    zero = prox_T_dist(off, 0.0)[:3, :3]
    rvec = cv2.Rodrigues(zero)[0].ravel()
    np.testing.assert_allclose(np.degrees(rvec), [1.0, -2.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(prox_T_dist(off, 30.0)[:3, :3], _rot_y(30.0) @ zero, atol=1e-12)


def _edge_errors(
    cam: CameraModel, frame: SimFrame, im: Imaging, marker_T: np.ndarray, x_mm: float
) -> np.ndarray:
    """Row-wise edge position of the marker's vertical border line x = x_mm, measured from the rendered
    pixels by the area integral of the box-filtered step, minus the analytic cv2.projectPoints crossing."""
    h = GEOM.marker_mm / 2.0
    ys = np.linspace(-h + 1.0, h - 1.0, 4001)
    pts = np.column_stack([np.full_like(ys, x_mm), ys, np.zeros_like(ys)])
    line = cam.project(pts @ marker_T[:3, :3].T + marker_T[:3, 3])
    order = np.argsort(line[:, 1])
    u_line, v_line = line[order, 0], line[order, 1]
    img = frame.image.astype(np.float64)
    errs = []
    for r in range(math.ceil(v_line[0]) + 1, math.floor(v_line[-1])):
        e_true = float(np.interp(r, v_line, u_line))
        c0, c1 = round(e_true) - 3, round(e_true) + 3
        f = (im.white_level - img[r, c0 : c1 + 1]) / (im.white_level - im.black_level)  # dark fraction
        dark_right = f[-1] > 0.5
        assert min(f[0], 1 - f[-1]) < 0.02 if dark_right else min(1 - f[0], f[-1]) < 0.02
        s = f.sum()
        errs.append((c1 + 0.5 - s) - e_true if dark_right else (c0 - 0.5 + s) - e_true)
    return np.array(errs)


def test_edges_match_projection_exactly() -> None:
    cam = reference_camera(dist=(-0.25, 0.1, 0.001, -0.001, 0.0))
    pose = POSE.copy()
    pose[:3, 3] += (-25.0, 20.0, 0.0)  # off-centre, where distortion moves edges by several px
    frame = render(cam, GEOM, pose, 20.0, CRISP, np.random.default_rng(1))
    errs = np.concatenate(
        [
            _edge_errors(cam, frame, CRISP, T, x)
            for T in (frame.cam_T_prox, frame.cam_T_dist)
            for x in (-GEOM.marker_mm / 2, GEOM.marker_mm / 2)
        ]
    )
    assert len(errs) > 150
    assert abs(errs.mean()) < 0.005
    assert np.sqrt(np.mean(errs**2)) < 0.02
    assert np.abs(errs).max() < 0.05


def test_lens_blurs_before_the_pixels_integrate() -> None:
    # an upright marker's left edge, moved across the pixel grid: each pixel is the edge blurred by the lens
    # and then integrated over the pixel (measured: within 2.9 grey levels of that at 8 x 8 subsamples;
    # blurring the pixels' values instead is up to 14.5 off where the edge falls near a pixel centre)
    cam = reference_camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    im = Imaging(blur_px=0.6, noise_sigma=0.0, supersample=8, links=False)
    worst = 0.0
    for shift_px in (0.0, 0.13, 0.25, 0.37, 0.5):
        pose = look_at(112.0, 0.0)
        pose[0, 3] += shift_px * pose[2, 3] / cam.K[0, 0]
        frame = render(cam, GEOM, pose, 0.0, im, np.random.default_rng(0))
        c = frame.corners_px[30]
        edge = 0.5 * (c[0, 0] + c[3, 0])
        xs = np.arange(int(edge) - 3, int(edge) + 4)
        rows = np.arange(int(c[0, 1]) + 8, int(c[3, 1]) - 8)

        def ramp(z: np.ndarray) -> np.ndarray:  # the integral of the normal distribution function
            return z * ndtr(z) + np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)

        s = im.blur_px
        dark = s * (ramp((xs + 0.5 - edge) / s) - ramp((xs - 0.5 - edge) / s))  # share of each pixel in the border
        want = im.white_level - (im.white_level - im.black_level) * dark
        worst = max(worst, float(np.abs(frame.image[rows][:, xs].mean(0) - want).max()))
    assert worst < 4.5


def test_occlusion() -> None:
    frame = render(CAM, GEOM, POSE, 20.0, CRISP, np.random.default_rng(1), occlude=(42,))
    assert frame.visible == {30: True, 42: False}
    assert set(_detect(frame.image)) == {30}


def test_visibility_out_of_image_and_folded() -> None:
    pose = POSE.copy()
    pose[0, 3] += 45.0  # distal marker runs off the right edge
    frame = render(CAM, GEOM, pose, 0.0, Imaging(), np.random.default_rng(0))
    assert frame.visible[30] and not frame.visible[42]
    back = render(CAM, GEOM, POSE, 120.0, Imaging(), np.random.default_rng(0))
    assert back.visible[30] and not back.visible[42]  # distal face turned away from the camera


def test_determinism_and_imaging_options() -> None:
    im = Imaging(noise_sigma=3.0, jpeg_quality=80, illumination_gradient=0.2, color=True)
    a = render(CAM, GEOM, POSE, 10.0, im, np.random.default_rng(7)).image
    b = render(CAM, GEOM, POSE, 10.0, im, np.random.default_rng(7)).image
    c = render(CAM, GEOM, POSE, 10.0, im, np.random.default_rng(8)).image
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(a[..., 0], a[..., 2])
    assert set(_detect(a[..., 0])) == {30, 42}


def test_corners_consistent_with_poses(crisp_frame: SimFrame) -> None:
    mc = marker_corners(GEOM.marker_mm)
    T = crisp_frame.cam_T_dist
    np.testing.assert_allclose(T, crisp_frame.cam_T_prox @ prox_T_dist(GEOM, 20.0))
    np.testing.assert_allclose(crisp_frame.corners_px[42], CAM.project(mc @ T[:3, :3].T + T[:3, 3]))


def test_sequences() -> None:
    np.testing.assert_array_equal(held_angles([0, 10], 3), [0, 0, 0, 10, 10, 10])
    t, a = smooth_trajectory(2.0, 30.0, amplitude_deg=40.0, period_s=4.0)
    assert len(t) == 60 and t[1] == pytest.approx(1 / 30)
    assert a[0] == 0.0 and np.abs(a).max() <= 40.0


def test_light_falloff() -> None:
    from jointvision.sim.render import _light_gain

    gain = _light_gain(640, 480, Imaging(falloff=4.0))
    assert gain.max() == pytest.approx(1.0, abs=1e-3)  # brightest where the light's axis meets the image
    corners = [gain[0, 0], gain[0, -1], gain[-1, 0], gain[-1, -1]]
    assert min(corners) == pytest.approx(0.25, rel=1e-3)  # 4 times darker at the far corner
    assert _light_gain(640, 480, Imaging()) is None
    with pytest.raises(ValueError):
        _light_gain(640, 480, Imaging(falloff=0.5))


def test_specular_highlight_saturates_and_moves_with_the_view() -> None:
    lit = Imaging(highlight_level=90.0, noise_sigma=0.0, supersample=4)
    even = Imaging(noise_sigma=0.0, supersample=4)
    a = render(CAM, GEOM, POSE, 20.0, lit, np.random.default_rng(1)).image.astype(float)
    b = render(CAM, GEOM, POSE, 20.0, even, np.random.default_rng(1)).image.astype(float)
    added = a - b
    assert (a >= 255).sum() > 100  # the white margin clips where the highlight is brightest
    assert 85 <= added.max() <= 91  # +90 grey levels at its centre, on the black border too
    assert np.abs(added[:, :100]).max() < 1  # on the platforms only
    other = look_at(112.0, 25.0, azimuth_deg=120.0, roll_deg=7.0)
    c = render(CAM, GEOM, other, 20.0, lit, np.random.default_rng(1)).image.astype(float)
    d = render(CAM, GEOM, other, 20.0, even, np.random.default_rng(1)).image.astype(float)
    here = np.unravel_index(np.argmax(added), added.shape)
    there = np.unravel_index(np.argmax(c - d), added.shape)
    assert np.hypot(here[0] - there[0], here[1] - there[1]) > 10


def test_strong_defocus_is_gaussian() -> None:
    # blur 6 px at 1920x1080 is the crisp image convolved with a Gaussian of sigma 6, kernel and all: compared
    # with a reference convolution reaching 8 sigma (the crisp image was quantized: half a grey level)
    cam = reference_camera(1920, 1080)
    pose = look_at(112.0, 20.0, azimuth_deg=40.0)
    blurred = render(cam, GEOM, pose, 10.0, Imaging(blur_px=6.0, noise_sigma=0.0, supersample=4),
                     np.random.default_rng(0)).image.astype(np.float64)
    crisp = render(cam, GEOM, pose, 10.0, Imaging(blur_px=0.0, noise_sigma=0.0, supersample=4),
                   np.random.default_rng(0)).image.astype(np.float64)
    x = np.arange(-48, 49)
    k = np.exp(-0.5 * (x / 6.0) ** 2)
    ref = cv2.sepFilter2D(crisp, -1, k / k.sum(), k / k.sum(), borderType=cv2.BORDER_REFLECT_101)
    inner = (slice(60, -60), slice(60, -60))
    assert np.abs(blurred - ref)[inner].max() < 1.0


# ----------------------------------------------------------------------------- extra markers and chains
# A 320x240 camera with the focal length of the 640x480 one (half its field of view): the markers are about 50 px
# wide at 130 mm, where OpenCV's detector finds their corners to well within 0.5 px (at 30 px it does not, nor
# with supersample 2, whose 2x2 box filter moves edges by up to a quarter pixel).
SMALL = CameraModel(np.array([[748.0, 0.0, 161.0], [0.0, 749.0, 122.0], [0.0, 0.0, 1.0]]),
                    np.asarray(SIM_DISTORTION, dtype=np.float64), 320, 240)
SMALL_IM = Imaging(blur_px=0.0, noise_sigma=0.0, supersample=4)
SMALL_POSE = look_at(130.0, 10.0, azimuth_deg=30.0, roll_deg=5.0, target_mm=(15.0, -4.0, 0.0))
EXTRAS = InstrumentGeometry(extra_markers=(
    SimMarker("proximal", 7, rotvec_deg=(0.0, 0.0, 10.0), position_mm=(0.0, -14.0, 0.0)),
    SimMarker("distal", 11, rotvec_deg=(8.0, -5.0, 0.0), position_mm=(14.0, 0.0, 0.5)),
))


def _project_marker(cam: CameraModel, cam_T_m: np.ndarray, marker_mm: float) -> np.ndarray:
    """Corners of a marker at pose cam_T_m by cv2.projectPoints (independent of the renderer's projection)."""
    rvec = cv2.Rodrigues(cam_T_m[:3, :3])[0]
    uv, _ = cv2.projectPoints(marker_corners(marker_mm), rvec, cam_T_m[:3, 3], cam.K, cam.dist)
    return uv.reshape(4, 2)


def _detect_small(image: np.ndarray) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    dictionary = cv2.aruco.getPredefinedDictionary(EXTRAS.dictionary)
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(image)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2).astype(np.float64) for c, i in zip(corners, ids.ravel(), strict=True)}


@pytest.fixture(scope="module")
def extras_frame() -> SimFrame:
    return render(SMALL, EXTRAS, SMALL_POSE, 25.0, SMALL_IM, np.random.default_rng(1))


def test_extra_marker_poses_and_true_corners(extras_frame: SimFrame) -> None:
    f = extras_frame
    assert set(f.cam_T_markers) == set(f.corners_px) == set(f.visible) == {30, 42, 7, 11}
    np.testing.assert_allclose(f.cam_T_markers[30], f.cam_T_prox)
    np.testing.assert_allclose(f.cam_T_markers[42], f.cam_T_dist)
    # the poses are the link's primary marker pose times link_T_marker
    r7 = cv2.Rodrigues(np.radians([0.0, 0.0, 10.0]))[0]
    expect7 = f.cam_T_prox.copy()
    expect7[:3, :3] = f.cam_T_prox[:3, :3] @ r7
    expect7[:3, 3] = f.cam_T_prox[:3, :3] @ [0.0, -14.0, 0.0] + f.cam_T_prox[:3, 3]
    np.testing.assert_allclose(f.cam_T_markers[7], expect7, atol=1e-12)
    r11 = cv2.Rodrigues(np.radians([8.0, -5.0, 0.0]))[0]
    np.testing.assert_allclose(f.cam_T_markers[11][:3, :3], f.cam_T_dist[:3, :3] @ r11, atol=1e-12)
    np.testing.assert_allclose(f.cam_T_markers[11][:3, 3], f.cam_T_dist[:3, :3] @ [14.0, 0.0, 0.5]
                               + f.cam_T_dist[:3, 3], atol=1e-12)
    for marker_id in (7, 11):
        np.testing.assert_allclose(f.corners_px[marker_id],
                                   _project_marker(SMALL, f.cam_T_markers[marker_id], EXTRAS.marker_mm), atol=1e-9)
    poses = marker_poses(EXTRAS, SMALL_POSE, 25.0)
    assert list(poses) == [30, 42, 7, 11]
    for marker_id, T in poses.items():
        np.testing.assert_allclose(T, f.cam_T_markers[marker_id])


def test_extra_marker_is_detected_where_rendered(extras_frame: SimFrame) -> None:
    f = extras_frame
    assert all(f.visible.values())
    found = _detect_small(f.image)
    assert {7, 11} <= set(found)
    for marker_id in (7, 11):
        err = np.linalg.norm(found[marker_id] - f.corners_px[marker_id], axis=1)
        assert err.max() < 0.5, (marker_id, err)


def test_occluded_extra_marker() -> None:
    f = render(SMALL, EXTRAS, SMALL_POSE, 25.0, SMALL_IM, np.random.default_rng(1), occlude=(11,))
    assert f.visible == {30: True, 42: True, 7: True, 11: False}
    found = _detect_small(f.image)
    assert 11 not in found and {30, 42, 7} <= set(found)


def test_extra_marker_hidden_by_another_platform() -> None:
    # an extra marker 2 mm in front of the proximal marker, offset by half a platform: it hides part of it
    geom = InstrumentGeometry(extra_markers=(SimMarker("proximal", 7, position_mm=(5.0, 5.0, 2.0)),))
    f = render(SMALL, geom, SMALL_POSE, 25.0, SMALL_IM, np.random.default_rng(1))
    assert f.visible[7] and not f.visible[30] and f.visible[42]


def test_far_extra_marker_leaves_the_image_unchanged() -> None:
    im = Imaging(blur_px=0.6, noise_sigma=2.0, supersample=2, highlight_level=40.0, plume_level=60.0)
    plain = render(SMALL, InstrumentGeometry(), SMALL_POSE, 25.0, im, np.random.default_rng(3))
    for where in ((400.0, 0.0, 0.0), (0.0, 0.0, 500.0)):  # beside the view; behind the camera
        far = InstrumentGeometry(extra_markers=(SimMarker("distal", 5, position_mm=where),))
        f = render(SMALL, far, SMALL_POSE, 25.0, im, np.random.default_rng(3))
        assert np.array_equal(f.image, plain.image)
        assert not f.visible[5] and f.visible[30] and f.visible[42]


def test_extra_marker_validation() -> None:
    with pytest.raises(ValueError):
        InstrumentGeometry(extra_markers=(SimMarker("proximal", 7), SimMarker("distal", 7)))
    with pytest.raises(ValueError):
        InstrumentGeometry(extra_markers=(SimMarker("distal", 42),))
    with pytest.raises(ValueError):
        InstrumentGeometry(extra_markers=(SimMarker("proximal", 30),))
    with pytest.raises(ValueError):
        SimMarker("middle", 7)


CHAIN = (
    InstrumentGeometry(proximal_id=3, distal_id=4),
    InstrumentGeometry(proximal_id=4, distal_id=5, hinge_axis=(0.0, 0.0, 1.0), hinge_point_mm=(8.0, 0.0, 0.0)),
)
CHAIN_POSE = look_at(170.0, 10.0, azimuth_deg=20.0, target_mm=(16.0, 0.0, 0.0))


def test_chain_poses_corners_and_detection() -> None:
    angles = (20.0, -25.0)
    f = render_chain(SMALL, CHAIN, CHAIN_POSE, angles, SMALL_IM, np.random.default_rng(1))
    assert isinstance(f, ChainFrame) and f.angles_deg == angles and len(f.cam_T_links) == 3
    assert set(f.cam_T_markers) == set(f.corners_px) == {3, 4, 5}
    assert f.visible == {3: True, 4: True, 5: True}
    for k, marker_id in enumerate((3, 4, 5)):
        np.testing.assert_allclose(f.cam_T_markers[marker_id], f.cam_T_links[k])
        np.testing.assert_allclose(f.corners_px[marker_id],
                                   _project_marker(SMALL, f.cam_T_links[k], CHAIN[0].marker_mm), atol=1e-9)
    # consecutive link markers turn by the joint's angle about its hinge axis (no mount errors)
    for k, (g, a) in enumerate(zip(CHAIN, angles, strict=True)):
        rel = f.cam_T_links[k][:3, :3].T @ f.cam_T_links[k + 1][:3, :3]
        expect = Rotation.from_rotvec(np.radians(a) * np.asarray(g.hinge_axis))
        assert (Rotation.from_matrix(rel) * expect.inv()).magnitude() < 1e-9
        np.testing.assert_allclose(np.linalg.inv(f.cam_T_links[k]) @ f.cam_T_links[k + 1], prox_T_dist(g, a),
                                   atol=1e-9)
    found = _detect_small(f.image)
    assert set(found) == {3, 4, 5}
    for marker_id, det in found.items():
        assert np.linalg.norm(det - f.corners_px[marker_id], axis=1).max() < 0.5


def test_chain_of_one_joint_is_render() -> None:
    im = Imaging(blur_px=0.6, noise_sigma=2.0, supersample=2)
    one = render_chain(SMALL, (EXTRAS,), SMALL_POSE, (25.0,), im, np.random.default_rng(4), occlude=(7,))
    ref = render(SMALL, EXTRAS, SMALL_POSE, 25.0, im, np.random.default_rng(4), occlude=(7,))
    assert np.array_equal(one.image, ref.image)
    assert one.visible == ref.visible and set(one.corners_px) == set(ref.corners_px)


def test_chain_occlusion_and_validation() -> None:
    f = render_chain(SMALL, CHAIN, CHAIN_POSE, (20.0, -25.0), SMALL_IM, np.random.default_rng(1), occlude=(4,))
    assert f.visible == {3: True, 4: False, 5: True}
    assert 4 not in _detect_small(f.image)
    broken = (CHAIN[0], InstrumentGeometry(proximal_id=6, distal_id=5))
    with pytest.raises(ValueError):
        render_chain(SMALL, broken, CHAIN_POSE, (0.0, 0.0), SMALL_IM, np.random.default_rng(1))
    with pytest.raises(ValueError):
        render_chain(SMALL, (CHAIN[0], InstrumentGeometry(proximal_id=4, distal_id=5, marker_mm=8.0)),
                     CHAIN_POSE, (0.0, 0.0), SMALL_IM, np.random.default_rng(1))
    with pytest.raises(ValueError):
        render_chain(SMALL, CHAIN, CHAIN_POSE, (0.0,), SMALL_IM, np.random.default_rng(1))


def _box(corners_px: np.ndarray, pad_px: int) -> tuple[slice, slice]:
    lo = np.floor(corners_px.min(axis=0)).astype(int) - pad_px
    hi = np.ceil(corners_px.max(axis=0)).astype(int) + pad_px
    return slice(max(lo[1], 0), hi[1] + 1), slice(max(lo[0], 0), hi[0] + 1)


def test_effects_on_extra_markers(extras_frame: SimFrame) -> None:
    f = extras_frame
    base = f.image.astype(float)
    glared = Imaging(blur_px=0.0, noise_sigma=0.0, supersample=4, glare_marker=11, glare_level=120.0)
    smeared = Imaging(blur_px=0.0, noise_sigma=0.0, supersample=4, smear_marker=7, smear_opacity=0.8)
    for im, marker_id in ((glared, 11), (smeared, 7)):
        d = np.abs(render(SMALL, EXTRAS, SMALL_POSE, 25.0, im, np.random.default_rng(1)).image - base)
        assert d.max() > 30, marker_id
        d[_box(f.corners_px[marker_id], 12)] = 0.0  # the platform reaches 6 px beyond the marker, then blur
        assert d.max() == 0.0, marker_id  # on that marker only
    # motion blur moves the distal link's extra marker with the joint, not the proximal one's
    moving = Imaging(blur_px=0.0, noise_sigma=0.0, supersample=4, exposure_s=0.02, links=False)
    still = replace(moving, exposure_s=0.0)
    a = render(SMALL, EXTRAS, SMALL_POSE, 25.0, moving, np.random.default_rng(1), rate_deg_s=300.0).image
    b = render(SMALL, EXTRAS, SMALL_POSE, 25.0, still, np.random.default_rng(1)).image
    d = np.abs(a.astype(float) - b)
    assert d[_box(f.corners_px[11], 0)].max() > 30
    assert d[_box(f.corners_px[7], 0)].max() <= 1
