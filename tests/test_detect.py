import itertools

import cv2
import numpy as np
import pytest

from jointvision.camera import CameraModel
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
        for x, y in zip(a, b, strict=True):
            assert np.allclose(x.corners_px, y.corners_px, atol=1e-6)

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
        assert np.median(angles) < 1.5
        assert angles.max() < 5.0  # 30-44 px markers, tilt about in-plane axes is the weak direction

    def test_grid_board(self, data_dir):
        img = cv2.imread(str(data_dir / "gboriginal.jpg"), cv2.IMREAD_GRAYSCALE)
        cam = _tutorial_camera(data_dir)
        dets, angles, flagged = _pair_angles(img, str(data_dir / "tutorial_dict.yml"), cam)
        assert len(dets) == 35
        assert flagged <= 0.01 * (angles.size + flagged)
        assert np.median(angles) < 1.0
        assert np.percentile(angles, 95) < 4.0
        assert angles.max() < 6.0
        # about the sheet's normal (the markers turn in their own plane) the angle is far better determined
        _, in_plane, _ = _pair_angles(img, str(data_dir / "tutorial_dict.yml"), cam, axes=((0, 0, 1),))
        assert np.median(in_plane) < 0.6 and in_plane.max() < 2.0
