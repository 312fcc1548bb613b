import itertools

import cv2
import numpy as np
import pytest

from jointvision.camera.model import CameraModel
from jointvision.errors import ConfigError
from jointvision.joint import JointEstimator, JointModel
from jointvision.markers.detect import DetectorSettings, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.sim.scenes import SCENES, random_views, sim_camera


@pytest.fixture(scope="module")
def near_frames():
    return list(random_views(SCENES["near"], "y", 6, seed=3))


def _corner_errors(frames, refine):
    cam = sim_camera()
    det = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42}, cam, DetectorSettings(refine=refine))
    errs = []
    for f in frames:
        det.reset()
        found = det.detect(f.image)
        assert {d.marker_id for d in found} == {30, 42}
        for d in found:
            errs.append(np.linalg.norm(d.corners_px - f.corners_px[d.marker_id], axis=1))
            # ideal corners are the undistorted distorted corners
            assert np.allclose(cam.undistort_points(d.corners_px), d.corners_ideal_px, atol=1e-3)
    return np.concatenate(errs)


class TestMarkerDetector:
    def test_line_refinement_accuracy(self, near_frames):
        e = _corner_errors(near_frames, "lines")
        assert e.mean() < 0.05 and e.max() < 0.2

    def test_lines_beat_subpix(self, near_frames):
        assert _corner_errors(near_frames, "lines").mean() < 0.5 * _corner_errors(near_frames, "subpix").mean()

    def test_roi_tracking_same_result(self, near_frames):
        cam = sim_camera()
        d = load_dictionary("DICT_4X4_50")
        tracked = MarkerDetector(d, {30, 42}, cam)
        f = near_frames[0]
        tracked.detect(f.image)
        assert tracked._roi is not None
        a = tracked.detect(f.image)
        b = MarkerDetector(d, {30, 42}, cam, DetectorSettings(roi_tracking=False)).detect(f.image)
        # the detector's corners in the region can be a pixel off those of the whole image, and the edge
        # profiles are placed from them: the refined corners then agree within their noise (measured 0.015 px,
        # corner_sigma_px 0.024)
        for x, y in zip(a, b, strict=True):
            assert np.allclose(x.corners_px, y.corners_px, atol=0.03)

    def test_no_markers(self):
        det = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42})
        assert det.detect(np.full((120, 160), 128, np.uint8)) == []

    def test_bad_refine(self):
        with pytest.raises(ConfigError):
            MarkerDetector(load_dictionary("DICT_4X4_50"), settings=DetectorSettings(refine="magic"))


def _tutorial_camera(data_dir) -> CameraModel:
    fs = cv2.FileStorage(str(data_dir / "tutorial_camera_params.yml"), cv2.FILE_STORAGE_READ)
    return CameraModel(fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat().ravel(),
                       640, 480)


def _pair_angles(img, dspec, cam, ids=None, axes=((1, 0, 0), (0, 1, 0), (0, 0, 1))):
    d = load_dictionary(dspec)
    dets = MarkerDetector(d, ids, cam, DetectorSettings(roi_tracking=False)).detect(img)
    angles, flagged = [], 0
    for a, b in itertools.combinations(dets, 2):
        for ax in axes:
            m = JointModel(dictionary=dspec, proximal_id=a.marker_id, distal_id=b.marker_id, marker_mm=40, axis=ax)
            e = JointEstimator(m, cam.K).estimate([a, b])
            if e.has_angle:
                angles.append(abs(e.angle_deg))
            else:
                flagged += 1
    return dets, np.array(angles), flagged


class TestRealImages:
    """Markers printed on one flat sheet: the true relative angle about every axis is 0.

    Reached with the published intrinsics of these 640x480 photos (markers 23-60 px): median 0.6-0.7 deg,
    at most 4.5-5 deg about axes in the sheet's plane (a small marker's tilt is its weakest direction, and
    the photos' calibration and the sheet's flatness are not known better), and median 0.4 deg, at most
    1.5 deg about the sheet's normal."""

    def test_single_markers_sheet(self, data_dir):
        img = cv2.imread(str(data_dir / "singlemarkersoriginal.jpg"), cv2.IMREAD_GRAYSCALE)
        cam = _tutorial_camera(data_dir)
        dets = MarkerDetector(load_dictionary("DICT_6X6_250"), None, cam).detect(img)
        assert {d.marker_id for d in dets} == {23, 40, 62, 98, 124, 203}
        # 62 and 124 are printed turned in the sheet's plane; the four upright ones are compared on every axis
        _, angles, flagged = _pair_angles(img, "DICT_6X6_250", cam, {23, 40, 98, 203})
        assert flagged == 0
        assert np.median(angles) < 1.25  # measured: 0.61 deg
        assert angles.max() < 5.0  # 30-44 px markers, tilt about in-plane axes is the weak direction: 4.54

    def test_grid_board(self, data_dir):
        img = cv2.imread(str(data_dir / "gboriginal.jpg"), cv2.IMREAD_GRAYSCALE)
        cam = _tutorial_camera(data_dir)
        dets, angles, flagged = _pair_angles(img, str(data_dir / "tutorial_dict.yml"), cam)
        assert len(dets) == 35
        assert flagged <= 0.007 * (angles.size + flagged)  # measured: 6 of 1785 pairs
        assert np.median(angles) < 1.0  # measured: 0.69 deg
        assert np.percentile(angles, 95) < 4.0  # 3.49
        assert angles.max() < 6.0  # 5.08
        # about the sheet's normal (the markers turn in their own plane) the angle is far better determined
        _, in_plane, _ = _pair_angles(img, str(data_dir / "tutorial_dict.yml"), cam, axes=((0, 0, 1),))
        assert np.median(in_plane) < 0.6 and in_plane.max() < 2.0  # measured: 0.42, 1.46 deg


@pytest.fixture(scope="module")
def hd_pair():
    """Two 1080p frames with large markers (about 280 px), the second shifted out of the first's search
    region."""
    from jointvision.sim.instrument import look_at
    from jointvision.sim.render import Imaging, render
    from jointvision.sim.scenes import GEOMETRIES

    rng = np.random.default_rng(0)
    cam = sim_camera(1920, 1080)
    views = [look_at(60.0, 15.0, 30.0, 0.0, target) for target in ((8.0, 0.0, 0.0), (8.0, 9.0, 0.0))]
    return cam, [render(cam, GEOMETRIES["y"], T, 10.0, Imaging(supersample=2), rng) for T in views]


class TestFastSearch:
    def test_first_frame_searched_reduced(self, hd_pair, monkeypatch):
        import jointvision.markers.detect as detect

        cam, (a, _) = hd_pair
        d = load_dictionary("DICT_4X4_50")
        det = MarkerDetector(d, {30, 42}, cam)
        found = det.detect(a.image)
        assert det._scale == 2  # markers of about 280 px: found in the frame reduced twice
        # the corners as good as from a search at full resolution (measured 0.007 px apart, 0.043 px off)
        monkeypatch.setattr(detect, "COLD_SEARCH_MIN_PX", 10**9)
        full = MarkerDetector(d, {30, 42}, cam).detect(a.image)
        assert [x.marker_id for x in found] == [x.marker_id for x in full] == [30, 42]
        for x, y in zip(found, full, strict=True):
            assert np.abs(x.corners_px - y.corners_px).max() < 0.015
            assert np.abs(x.corners_px - a.corners_px[x.marker_id]).max() < 0.09

    def test_small_markers_not_searched_reduced(self, monkeypatch):
        import jointvision.markers.detect as detect
        from jointvision.sim.instrument import look_at
        from jointvision.sim.render import Imaging, render
        from jointvision.sim.scenes import GEOMETRIES

        cam = sim_camera(1920, 1080)
        img = render(cam, GEOMETRIES["y"], look_at(200.0, 15.0, 30.0), 10.0, Imaging(supersample=1),
                     np.random.default_rng(1))
        d = load_dictionary("DICT_4X4_50")
        det = MarkerDetector(d, {30, 42}, cam)
        searched = []
        raw = det._raw_detect

        def counting(gray, x0=0, y0=0, scale=1, fast=False):
            searched.append((gray.shape, scale))
            return raw(gray, x0, y0, scale, fast)

        monkeypatch.setattr(det, "_raw_detect", counting)
        found = det.detect(img.image)
        assert {x.marker_id for x in found} == {30, 42} and det._scale == 1
        # markers of about 85 px: the corners a reduced search found are dropped, the region around them is
        # searched at full resolution (not the whole frame), to the corners the whole frame's search gives
        assert searched[0] == ((1080, 1920), 2) and len(searched) == 2
        assert searched[1][1] == 1 and searched[1][0][0] * searched[1][0][1] < 0.1 * 1920 * 1080
        monkeypatch.setattr(detect, "COLD_SEARCH_MIN_PX", 10**9)
        full = MarkerDetector(d, {30, 42}, cam).detect(img.image)
        for x, y in zip(found, full, strict=True):
            assert np.array_equal(x.corners_px, y.corners_px)

    def test_hidden_marker_searched_at_full_resolution_now_and_then(self, hd_pair, monkeypatch):
        # marker 43 missing (hidden): the first frame is searched at full resolution (it might be small there);
        # then for missing_search_frames frames the reduced search that finds the others is enough, then full
        # resolution again
        cam, (a, _) = hd_pair
        det = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42, 43}, cam)  # 43 is not in the frame
        scales = []
        raw = det._raw_detect

        def counting(gray, x0=0, y0=0, scale=1, fast=False):
            found = raw(gray, x0, y0, scale, fast)
            scales.append((scale, gray.shape == a.image.shape[:2]))
            return found

        monkeypatch.setattr(det, "_raw_detect", counting)
        n = det.settings.missing_search_frames
        for _ in range(n + 2):
            assert {x.marker_id for x in det.detect(a.image)} == {30, 42}
        full = [k for k, (scale, whole) in enumerate(scales) if whole and scale == 1]
        assert len(full) == 2  # the first frame and once after missing_search_frames frames
        assert sum(1 for scale, whole in scales if whole and scale == 2) >= n

    def test_marker_leaving_the_region_found_in_that_frame(self, hd_pair):
        cam, (a, b) = hd_pair
        det = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42}, cam)
        det.detect(a.image)
        x0, y0, x1, y1 = det._roi
        assert b.corners_px[30][:, 1].max() > y1 or b.corners_px[42][:, 1].max() > y1  # out of the region
        found = det.detect(b.image)
        assert {x.marker_id for x in found} == {30, 42}
        # measured 0.005 and 0.174 px (the distal marker's view is as hard at full resolution)
        assert max(np.abs(x.corners_px - b.corners_px[x.marker_id]).max() for x in found) < 0.35
