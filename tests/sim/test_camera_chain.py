"""The renderer's real-camera chain: each effect does what a camera's does, measured against a hand model (an
erf step, the cos^4-like fall-off, the noise's variance), and a webcam scene runs through the real detector."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.optimize import curve_fit
from scipy.special import erf

from jointvision.markers.detect import DetectorSettings, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.sim.motion import Motion
from jointvision.sim.render import Imaging, _camera_chain, _field_blur, _processed, _sensor_noise, _vignette
from jointvision.sim.scenes import SCENES, sequence, sim_camera

X = np.arange(64, dtype=np.float64)


def _step(edge_px: float, blur_px: float = 0.7, rows: int = 64) -> np.ndarray:
    prof = 20.0 + 210.0 * 0.5 * (1.0 + erf((X - edge_px) / (blur_px * math.sqrt(2.0))))
    return np.tile(prof.astype(np.float32), (rows, 1))


def _fitted_edge(img: np.ndarray, start: float) -> float:
    def model(x, a, b, e, s):
        return a + b * 0.5 * (1.0 + erf((x - e) / (s * math.sqrt(2.0))))

    return float(np.mean([curve_fit(model, X, r, p0=[20.0, 210.0, start, 0.7])[0][2] for r in img[8:-8]]))


def test_vignetting_is_the_loss_asked_at_the_corners():
    v = _vignette(640, 480, 0.3)
    assert v[240, 320] == pytest.approx(1.0, abs=2e-4)  # the centre (between pixels: r^2 ~ 1e-5)
    for y, x in ((0, 0), (0, 639), (479, 0), (479, 639)):
        assert v[y, x] == pytest.approx(0.7, abs=1e-6)
    with pytest.raises(ValueError, match="vignetting"):
        _vignette(64, 48, 1.0)


def test_field_blur_grows_towards_the_corners():
    img = np.zeros((201, 201), np.float32)
    img[:, 100:] = 200.0
    out = _field_blur(img, 0.0, 2.0)
    centre, corner = out[100], out[0]
    width = [int(np.count_nonzero((r > 20) & (r < 180))) for r in (centre, corner)]
    assert width[0] <= 1 and width[1] >= 4  # the step untouched at the centre row's middle, blurred at the corner


def test_shot_noise_grows_with_the_signal():
    rng = np.random.default_rng(0)
    im = Imaging(noise_sigma=1.0, shot_noise=0.2)
    for level in (20.0, 200.0):
        n = _sensor_noise(np.full((400, 400), level, np.float32), im, rng)
        assert n.var() == pytest.approx(1.0 + 0.2 * level, rel=0.02)


def test_sharpening_overshoots_at_an_edge():
    out = _processed(_step(32.0), Imaging(sharpen_amount=1.0, sharpen_radius_px=1.0))
    row = out[32]
    assert row.max() > 230.0 + 0.05 * 210.0 and row.min() < 20.0 - 0.05 * 210.0
    assert _fitted_edge(out, 32.0) == pytest.approx(32.0, abs=1e-3)  # symmetric: the edge stays (measured 2e-5)


@pytest.mark.parametrize("edge_px", [31.0, 31.3, 31.5, 31.8])
def test_the_bayer_chain_keeps_grey_and_the_edge(edge_px):
    rng = np.random.default_rng(1)
    im = Imaging(bayer=True, noise_sigma=0.0)
    flat = cv2.cvtColor(_camera_chain(np.full((32, 32), 150.0, np.float32), im, rng), cv2.COLOR_BGR2GRAY)
    assert np.abs(flat.astype(float) - 150.0).max() <= 1.0  # white-balanced back to grey (the luma)
    out = cv2.cvtColor(_camera_chain(_step(edge_px), im, rng), cv2.COLOR_BGR2GRAY).astype(np.float64)
    # the demosaic moves each colour's edge by up to 0.15 px with its phase on the mosaic, the luma less
    # (measured: 0.002-0.026 px)
    assert _fitted_edge(out, edge_px) == pytest.approx(edge_px, abs=0.05)


def test_a_webcam_scene_through_the_detector():
    spec = SCENES["webcam"]
    assert spec.imaging.bayer and spec.imaging.sharpen_amount > 0
    cam = sim_camera(spec.width, spec.height)
    _, frame = next(iter(sequence(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=1), "y", spec, 0)))
    assert frame.image.ndim == 2 and frame.image.dtype == np.uint8
    dets = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42}, cam,
                          DetectorSettings(roi_tracking=False)).detect(frame.image)
    assert {d.marker_id for d in dets} == {30, 42}
    err = np.concatenate([np.linalg.norm(d.corners_px - frame.corners_px[d.marker_id], axis=1) for d in dets])
    plain = replace(spec, imaging=replace(spec.imaging, bayer=False, sharpen_amount=0.0, denoise=0.0))
    _, pframe = next(iter(sequence(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=1), "y", plain, 0)))
    pdets = MarkerDetector(load_dictionary("DICT_4X4_50"), {30, 42}, cam,
                           DetectorSettings(roi_tracking=False)).detect(pframe.image)
    perr = np.concatenate([np.linalg.norm(d.corners_px - pframe.corners_px[d.marker_id], axis=1) for d in pdets])
    assert np.sqrt((perr**2).mean()) < 0.08  # measured 0.039 px: the chain's own share is the rest
    assert np.sqrt((err**2).mean()) < 0.16  # measured 0.078 px (0.039 without the camera's chain)
