"""Hard scenes: the renderer's smear, plume, glare, motion blur and drifting camera, and the tracker under them
(the detection rate and the accuracy degrade gracefully; no frame is wrong without a flag)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from jointvision.sim.hard import WRONG_MIN_DEG, WRONG_SIGMAS, HardResult, run_condition
from jointvision.sim.instrument import InstrumentGeometry, look_at
from jointvision.sim.motion import Motion
from jointvision.sim.render import Imaging, render
from jointvision.sim.scenes import SCENES, sequence, sim_camera, with_imaging

CAM = sim_camera()
GEOM = InstrumentGeometry()
POSE = look_at(120.0, 20.0, azimuth_deg=30.0)
PLAIN = Imaging(blur_px=0.6, noise_sigma=0.0, supersample=2)


def _render(imaging: Imaging, seed: int = 0, angle_deg: float = 10.0, rate_deg_s: float = 0.0):
    return render(CAM, GEOM, POSE, angle_deg, imaging, np.random.default_rng(seed), rate_deg_s=rate_deg_s)


def _box(corners: np.ndarray, margin_px: float) -> tuple[slice, slice]:
    lo, hi = np.floor(corners.min(axis=0) - margin_px).astype(int), np.ceil(corners.max(axis=0) + margin_px)
    return slice(lo[1], int(hi[1])), slice(lo[0], int(hi[0]))


class TestImaging:
    def test_hard_fields_off_leave_the_image_unchanged(self) -> None:
        base = _render(Imaging()).image
        off = Imaging(smear_marker=42, glare_marker=30, exposure_s=0.03)  # no opacity, no level
        assert np.array_equal(_render(off, rate_deg_s=0.0).image, base)  # exposure without motion
        assert np.array_equal(_render(Imaging(), rate_deg_s=100.0).image, base)  # motion without exposure

    def test_smear_darkens_a_band_of_the_marker_only(self) -> None:
        clean = _render(PLAIN)
        smeared = _render(Imaging(blur_px=0.6, noise_sigma=0.0, supersample=2, smear_marker=42,
                                  smear_width_mm=2.0, smear_opacity=0.6, smear_level=120.0))
        diff = np.abs(smeared.image.astype(int) - clean.image.astype(int))
        rows, cols = _box(clean.corners_px[42], 12)
        outside = diff.copy()
        outside[rows, cols] = 0
        assert outside.max() == 0
        assert diff[rows, cols].max() > 40  # white cells pulled towards 120 by 0.6 of 110 levels
        assert (diff > 10).sum() > 100

    def test_glare_saturates_part_of_the_marker(self) -> None:
        clean = _render(PLAIN)
        glared = _render(Imaging(blur_px=0.6, noise_sigma=0.0, supersample=2, glare_marker=30,
                                 glare_level=255.0, glare_radius_mm=2.0))
        rows, cols = _box(clean.corners_px[30], 0)
        sat = glared.image[rows, cols] == 255
        assert 100 < sat.sum() < 0.3 * sat.size  # a patch, not the whole marker (2 mm of 9 mm)
        assert (clean.image == 255).sum() == 0

    def test_plume_glows_beside_the_tip_and_flickers(self) -> None:
        im = Imaging(blur_px=0.6, noise_sigma=0.0, supersample=2, plume_level=300.0, plume_flicker=0.4)
        a, b, a2 = _render(im, 1), _render(im, 2), _render(im, 1)
        clean = _render(PLAIN)
        assert np.array_equal(a.image, a2.image)  # the flicker comes from the rng: reproducible
        glow = a.image.astype(int) - clean.image.astype(int)
        assert glow.min() >= 0 and glow.max() > 50
        peak = np.unravel_index(np.argmax(glow), glow.shape)[::-1]
        d_dist = np.linalg.norm(peak - a.corners_px[42].mean(axis=0))
        d_prox = np.linalg.norm(peak - a.corners_px[30].mean(axis=0))
        assert d_dist < d_prox  # beside the distal link's tip
        assert abs(int(b.image.astype(int).sum()) - int(a.image.astype(int).sum())) > 1000  # flickers

    def test_motion_blur_smears_the_distal_marker_only(self) -> None:
        im = Imaging(blur_px=0.6, noise_sigma=0.0, supersample=2, exposure_s=0.03)
        sharp, moving = _render(PLAIN), _render(im, rate_deg_s=120.0)
        diff = np.abs(moving.image.astype(int) - sharp.image.astype(int))
        rows, cols = _box(sharp.corners_px[30], 2)
        assert diff[rows, cols].max() <= 1  # the proximal marker does not move (its neighbour's edge aside)
        rows, cols = _box(sharp.corners_px[42], 2)
        assert diff[rows, cols].max() > 30
        assert moving.angle_deg == 10.0  # the truth is the angle at mid-exposure

    def test_rates_and_a_drifting_camera(self) -> None:
        m = Motion(kind="smooth", duration_s=1.0, amplitude_deg=40.0, period_s=2.0)
        t, a = m.angles()
        num = np.gradient(a, t)
        assert np.allclose(m.rates_deg_s()[1:-1], num[1:-1], atol=2.0)  # 126 deg/s at most
        assert not Motion(kind="sweep").rates_deg_s().any()
        spec = with_imaging(SCENES["near"], supersample=1)
        frames = [f for _, f in sequence(Motion(duration_s=1.0), "y", spec, pan_mm_s=(-60.0, 0.0))]
        first_hidden = [i for i, f in enumerate(frames) if not f.visible[42]]
        assert frames[0].visible == {30: True, 42: True}
        assert first_hidden and not frames[-1].visible[42]
        assert frames[first_hidden[0]].visible[30]  # the distal marker leaves first


@functools.cache
def _run(name: str) -> HardResult:
    return run_condition(name, duration_s=1.0)  # 30 frames, the near scene, supersample 2, seed 0


# condition: (measured share at least, at most), RMS of the measured frames at most (deg, about twice the
# measured value); measured (seed 0, 30 frames): clean 100 %, 0.142 deg; smear 100 %, 0.381; smear edge 100 %
# (all flagged weak_side), 1.73; smear opaque 0 %; leaving view 63 %, 0.348; plume 100 %, 0.145; plume close
# 80 %, 0.221; plume on marker 7 %, 0.267; glare small 90 %, 0.143 (60 %, 0.24 with a search every frame);
# glare 0 %; motion 30 ms 100 %, 0.147; motion 60 ms 100 %, 0.170
EXPECTED = {
    "clean": ((0.9, 1.0), 0.3),
    "smear": ((0.9, 1.0), 0.6),
    "smear edge": ((0.9, 1.0), 2.5),
    "smear opaque": ((0.0, 0.0), None),
    "leaving view": ((0.45, 0.8), 0.7),
    "plume": ((0.9, 1.0), 0.3),
    "plume close": ((0.5, 0.95), 0.45),
    "plume on marker": ((0.0, 0.3), 0.55),
    "glare small": ((0.3, 1.0), 0.3),  # refined from predicted corners, most frames are measured
    "glare": ((0.0, 0.0), None),
    "motion 30 ms": ((0.9, 1.0), 0.3),
    "motion 60 ms": ((0.9, 1.0), 0.35),
}


class TestTrackerUnderHardScenes:
    @pytest.mark.parametrize("name", list(EXPECTED))
    def test_degrades_gracefully_and_never_wrong_silently(self, name: str) -> None:
        r = _run(name)
        assert r.frames == 30
        (lo, hi), rms_max = EXPECTED[name]
        assert lo <= r.measured_share <= hi
        if rms_max is None:  # nothing measured: no RMS to bound
            assert r.measured_share == 0.0 and not r.measured.any()
        else:
            assert r.measured.any() and r.rms_deg() <= rms_max
        wrong = r.wrong_unflagged
        assert wrong.size == 0, (
            f"{name}: {wrong.size} frames off by more than {WRONG_SIGMAS} sigma and {WRONG_MIN_DEG} deg without "
            f"a flag: errors {r.err_deg[wrong]}, sigma {r.sigma_deg[wrong]}")
        assert r.flagged[~r.measured].all()  # a frame without an angle always says why

    def test_what_the_flags_say(self) -> None:
        assert set(_run("smear opaque").statuses) == {"missing_distal"}
        assert set(_run("glare").statuses) == {"missing_proximal"}
        assert _run("smear edge").flagged.all()  # an edge half covered: weak_side, not a silent error
        leaving = _run("leaving view").statuses
        gone = leaving.index("missing_distal")
        assert set(leaving[:gone]) == {"ok"} and set(leaving[gone:]) <= {"missing_distal", "missing_both"}

    def test_the_plume_costs_more_the_closer_it_glows(self) -> None:
        shares = [_run(n).measured_share for n in ("plume", "plume close", "plume on marker")]
        assert shares[0] > shares[1] > shares[2]
        assert _run("plume on marker").flagged_share > 0.5


def test_track_sim_condition(tmp_path):
    import csv

    from typer.testing import CliRunner

    from jointvision.cli import app

    runner = CliRunner()
    out = tmp_path / "a.csv"
    res = runner.invoke(app, ["track", "sim", "--sim-condition", "smear opaque", "--frames", "4", "--out", str(out)])
    assert res.exit_code == 0, res.output
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and all(r["status"] == "missing_distal" and not r["angle_deg"] for r in rows)
    res = runner.invoke(app, ["track", "sim", "--sim-condition", "fog", "--frames", "1"])
    assert res.exit_code == 2 and "--sim-condition must be one of" in res.output
