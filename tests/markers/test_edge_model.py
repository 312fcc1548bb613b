"""The edge-profile model: synthetic profiles with an analytic truth, and rendered markers."""

import numpy as np
import pytest
from scipy.special import ndtr

from jointvision.markers.detect import QUALITY_OK, QUALITY_WEAK_SIDE, DetectorSettings, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.markers.edge_model import MarkerLayout, centroid_edges, fit_profiles, refine_corners_model
from jointvision.sim.instrument import InstrumentGeometry, look_at
from jointvision.sim.render import Imaging, render
from jointvision.sim.scenes import sim_camera

P = 32
BORDER, MARGIN = 9.0, 6.0  # px: the cell rows inside the edge, the platform edge outside it


def synthetic(sigma, margin_true=MARGIN, slope=3.0, highlight=0.0, lit=None, noise=1.0, seed=0, behind=0.0):
    """Sampler of P profiles across a blurred marker edge at a random offset per profile (the truth), with
    a linear background, the border's inner edge (a white or black cell row) at -BORDER and the platform
    edge (to a grey background) at +margin_true, Gaussian blur ``sigma``, noise and saturation at 255.
    ``highlight`` grey levels are added (smoothly) to the profiles ``lit``; behind the platform edge the slope
    changes by ``behind`` grey levels per 10 px (blurred as the rest)."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-1.0, 1.0, P)
    bg = rng.choice([75.0, 90.0, 120.0], P)
    inner = rng.choice([20.0, 230.0], P)
    lit = np.ones(P, bool) if lit is None else lit

    def sample(S):
        x = S - truth[:, None]

        def step(d):
            return ndtr((x - d) / sigma)

        y = 20.0 + slope * x / 10.0 + highlight * lit[:, None] * np.exp(-0.5 * ((x - 2.0) / 15.0) ** 2)
        y += (inner[:, None] - 20.0) * (1.0 - step(-BORDER)) + 210.0 * step(0.0)
        y += (bg[:, None] - 230.0) * step(margin_true)
        if behind:
            z = (x - margin_true) / sigma
            y += behind / 10.0 * sigma * (z * ndtr(z) + np.exp(-0.5 * z**2) / np.sqrt(2.0 * np.pi))
        y += rng.normal(0.0, noise, S.shape)
        sat = y >= 254.0
        return np.minimum(np.rint(y), 255.0), ~sat, sat, None

    return sample, truth


def pixelated(optics, highlight=0.0, lit=None, noise=1.0, seed=0, interpolation_blur=True):
    """Sampler of P profiles along image rows across a marker edge blurred by the lens (``optics`` px) and
    integrated over the pixels, read between the pixel centres by linear interpolation (as the refinement reads),
    the pixel centres at a random phase per profile; ``highlight`` grey levels added to the profiles ``lit``,
    pixels saturated at 255 (a sample is saturated when one of its pixels is)."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-1.0, 1.0, P)
    phase = rng.uniform(0.0, 1.0, P)
    bg = rng.choice([75.0, 90.0, 120.0], P)
    lit = np.zeros(P, bool) if lit is None else lit

    def share(x):  # of the pixel centred at x, the part beyond the edge at 0
        def ramp(z):
            return z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)
        return optics * (ramp((x + 0.5) / optics) - ramp((x - 0.5) / optics))

    def sample(S):
        x = S - phase[:, None]
        k0 = np.floor(x)
        t = x - k0
        k = np.arange(k0.min(), k0.max() + 2)  # the pixels the samples are read from
        rel = k[None, :] + phase[:, None] - truth[:, None]
        y = 20.0 + 210.0 * share(rel) + (bg[:, None] - 230.0) * share(rel - MARGIN)
        y += highlight * lit[:, None] * np.exp(-0.5 * ((rel - 2.0) / 15.0) ** 2)
        pixels = np.minimum(np.rint(y + rng.normal(0.0, noise, y.shape)), 255.0)
        i = (k0 - k[0]).astype(int)
        a, b = np.take_along_axis(pixels, i, 1), np.take_along_axis(pixels, i + 1, 1)
        sat = (a >= 254.0) | (b >= 254.0)
        return (1 - t) * a + t * b, ~sat, sat, t * (1 - t) - 1.0 / 6.0 if interpolation_blur else None

    return sample, truth


def fit(sample, tolerance=0.0):
    s0 = np.arange(-5.0, 5.01, 0.5)
    y0, v0, _, _ = sample(np.broadcast_to(s0, (P, s0.size)))
    e0, w0, ok = centroid_edges(s0, y0, v0, 3.0)
    side = np.repeat(np.arange(4), P // 4)
    inner = np.tile([BORDER, 2 * BORDER, 3 * BORDER], (P, 1))
    return fit_profiles(sample, side, inner, np.full(P, MARGIN), e0, float(np.median(w0[ok])), 3.0, usable=ok,
                        margin_tolerance=tolerance), e0, ok


class TestFitProfiles:
    # measured: edge RMS 0.005 / 0.010 / 0.025 px, blur within 0.3 %
    @pytest.mark.parametrize("sigma, tol_px", [(0.8, 0.012), (1.5, 0.02), (2.5, 0.05)])
    def test_blurred_step_beside_the_platform_and_the_pattern(self, sigma, tol_px):
        sample, truth = synthetic(sigma)
        f, _, _ = fit(sample)
        assert f.usable.all()
        err = f.edge - truth
        assert abs(err.mean()) < 0.5 * tol_px
        assert np.sqrt(np.mean(err**2)) < tol_px
        assert f.sigma[0] == pytest.approx(sigma, rel=0.01)

    def test_centroid_is_pulled_by_the_platform_edge(self):
        # what the model is for: the plain derivative centroid is pulled inwards once the blur reaches the
        # platform edge
        sample, truth = synthetic(2.5)
        f, e0, ok = fit(sample)
        assert np.mean(e0[ok] - truth[ok]) < -0.2
        assert abs(np.mean(f.edge - truth)) < 0.025

    # measured at blur 1.5 px: mean |0.0077-0.0092| px, RMS 0.013-0.014 px; the model without a slope of its
    # own behind the platform edge was off by 0.019-0.021 px on the same profiles (RMS 0.022-0.024 px). At
    # 1.1 px: mean |0.0060-0.0078| px, RMS 0.009-0.011 px; without that slope |0.012-0.014| px
    @pytest.mark.parametrize("behind", [-30.0, 30.0])
    @pytest.mark.parametrize("sigma, mean_px, rms_px", [(1.1, 0.011, 0.016), (1.5, 0.013, 0.02)])
    def test_light_behind_the_platform_does_not_move_the_edge(self, behind, sigma, mean_px, rms_px):
        # a highlight on the platform ends at its edge: behind it the slope changes by 3 grey levels per px
        errs = []
        for seed in range(3):
            sample, truth = synthetic(sigma, behind=behind, seed=seed)
            f, _, _ = fit(sample)
            assert f.usable.all()
            errs.append(f.edge - truth)
        err = np.concatenate(errs)
        assert abs(err.mean()) < mean_px and np.sqrt(np.mean(err**2)) < rms_px

    def test_brightness_gradient_does_not_move_the_edge(self):
        # 60 grey levels per 10 px across the edge (a steep fall-off or the flank of a highlight, just short of
        # saturating the white margin); measured: mean 0.0005 px, RMS 0.012 px
        sample, truth = synthetic(1.5, slope=60.0)
        f, _, _ = fit(sample)
        assert f.usable.all() and not f.clipped.any()
        err = f.edge - truth
        assert abs(err.mean()) < 0.01 and np.sqrt(np.mean(err**2)) < 0.02

    def test_platform_cut_narrow(self):
        # a platform margin 1/6 narrower than nominal biases the edge when held as given; a tolerance fits it
        sample, truth = synthetic(1.5, margin_true=5.0)
        held, _, _ = fit(sample)
        assert np.mean(held.edge - truth) < -0.15
        free, _, _ = fit(sample, tolerance=0.3)
        assert abs(np.mean(free.edge - truth)) < 0.008  # measured 0.0037
        assert free.margin_scale == pytest.approx(5.0 / 6.0, abs=0.0012)  # measured 0.0005 off

    def test_saturated_profiles(self):
        # half the profiles under a highlight that clips the white margin at 255: their step height is that
        # of the others, their edge found from what is left of it
        lit = np.arange(P) % 2 == 0
        sample, truth = synthetic(1.5, highlight=60.0, lit=lit)
        f, _, _ = fit(sample)
        assert f.clipped[lit].all() and not f.clipped[~lit].any()
        assert f.usable.sum() >= P - 2
        err = (f.edge - truth)[f.usable]
        assert np.sqrt(np.mean(err**2)) < 0.06  # measured 0.03
        assert f.sigma[0] == pytest.approx(1.5, rel=0.03)

    def test_clipped_edges_read_between_pixel_centres(self):
        # a highlight clips the white margin of a quarter of the profiles; a sharp lens (0.4 px): the blur of
        # each sample's interpolation (none at a pixel centre) decides the step the clipped profiles are held
        # to. Measured over 6 seeds: the clipped profiles' edges 0.039 px RMS, 0.063 with the interpolation's
        # blur taken as alike for all samples
        lit = np.zeros(P, bool)
        lit[8:16] = True
        rms = {}
        for alike in (False, True):
            err = []
            for seed in range(6):
                sample, truth = pixelated(0.4, 90.0, lit, seed=seed, interpolation_blur=not alike)
                f, _, _ = fit(sample)
                assert f.clipped[lit].all() and not f.clipped[~lit].any()
                err.append((f.edge - truth)[lit & f.usable])
            rms[alike] = np.sqrt(np.mean(np.concatenate(err) ** 2))
        assert rms[False] < 0.06
        assert rms[False] < 0.75 * rms[True]

    def test_all_profiles_saturated_are_not_fitted(self):
        sample, _ = synthetic(1.5, highlight=60.0)
        f, _, _ = fit(sample)
        assert f.clipped.all() and not f.usable.any()


CAM = sim_camera()
GEOM = InstrumentGeometry()
POSE = look_at(115.0, 22.0, azimuth_deg=30.0, roll_deg=7.0)


def _detect(imaging, refine="model", seed=1, spoil=None):
    frame = render(CAM, GEOM, POSE, 20.0, imaging, np.random.default_rng(seed))
    image = frame.image if spoil is None else spoil(frame.image.copy(), frame.corners_px)
    det = MarkerDetector(load_dictionary("DICT_4X4_50"), (30, 42), CAM,
                         DetectorSettings(refine=refine, roi_tracking=False))
    dets = det.detect(image)
    assert {d.marker_id for d in dets} == {30, 42}
    err = np.concatenate([np.linalg.norm(d.corners_px - frame.corners_px[d.marker_id], axis=1) for d in dets])
    return dets, err


class TestRenderedMarkers:
    def test_defocus(self):
        # blur 2.5 px on 55 px markers: measured corner error 0.037 RMS / 0.059 max (the centroid: 0.5 / 0.7)
        dets, err = _detect(Imaging(blur_px=2.5, supersample=4))
        assert np.sqrt(np.mean(err**2)) < 0.07 and err.max() < 0.12
        assert len(dets) == 2  # measured: blur 0.025 px off at most, corner sigma 0.026 px at most
        assert all(d.quality == QUALITY_OK and d.blur_px == pytest.approx(2.5, abs=0.05) for d in dets)
        assert all(0 < d.corner_sigma_px < 0.05 for d in dets)
        _, old = _detect(Imaging(blur_px=2.5, supersample=4), refine="lines")
        assert np.sqrt(np.mean(old**2)) > 4 * np.sqrt(np.mean(err**2))

    def test_highlight(self):
        # +90 grey levels over the markers, the white margin clipped at 255: measured 0.017 RMS / 0.032 max
        # (the centroid: 0.15 / 0.39)
        dets, err = _detect(Imaging(highlight_level=90.0, supersample=4))
        assert np.sqrt(np.mean(err**2)) < 0.035 and err.max() < 0.065
        _, old = _detect(Imaging(highlight_level=90.0, supersample=4), refine="lines")
        assert np.sqrt(np.mean(old**2)) > 4 * np.sqrt(np.mean(err**2))

    def test_even_light(self):
        dets, err = _detect(Imaging(supersample=4))
        assert np.sqrt(np.mean(err**2)) < 0.027 and err.max() < 0.05  # measured 0.015 / 0.031
        assert len(dets) == 2 and all(d.blur_px == pytest.approx(0.6, abs=0.006) for d in dets)  # 0.0026 off

    def test_saturated_side_is_weak(self):
        def spoil(image, corners):
            # side 1 (corner 1 -> 2) of marker 42 saturated from just inside its edge to beyond the margin
            c = corners[42]
            a, b = c[1], c[2]
            n = np.array([b[1] - a[1], a[0] - b[0]]) / np.linalg.norm(b - a)
            if n @ (a - c.mean(0)) < 0:
                n = -n
            yy, xx = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
            d = (np.stack([xx, yy], -1) - a) @ n
            t = (np.stack([xx, yy], -1) - a) @ ((b - a) / np.linalg.norm(b - a))
            image[(d > -2.5) & (d < 6) & (t > -8) & (t < np.linalg.norm(b - a) + 8)] = 255
            return image

        dets, _ = _detect(Imaging(supersample=4), spoil=spoil)
        d42 = next(d for d in dets if d.marker_id == 42)
        assert d42.quality == QUALITY_WEAK_SIDE and 1 in d42.weak_sides
        assert d42.corner_sigma_px > 0.2  # no better than the detector's line
        assert next(d for d in dets if d.marker_id == 30).quality == QUALITY_OK

    def test_refine_corners_model_on_a_crop(self):
        frame = render(CAM, GEOM, POSE, 20.0, Imaging(blur_px=1.5, supersample=4), np.random.default_rng(3))
        c = frame.corners_px[30]
        x0, y0 = (np.floor(c.min(0)) - 25).astype(int)
        x1, y1 = (np.ceil(c.max(0)) + 25).astype(int)
        crop = frame.image[y0:y1, x0:x1].astype(np.float32)
        start = c + np.random.default_rng(0).uniform(-1.5, 1.5, c.shape)  # as far off as a detector's corners
        res = refine_corners_model(crop, start, None, MarkerLayout(), 3.0, origin=(int(x0), int(y0)))
        assert res is not None and not res.weak_sides
        # no camera: the ideal corners are the distorted ones (the truth is in distorted pixels)
        assert np.linalg.norm(res.corners_px - c, axis=1).max() < 0.04  # measured 0.019 px
        assert res.blur_px == pytest.approx(1.5, abs=0.006)  # measured 0.0027 px off


def test_side_lines_are_the_weighted_total_least_squares_lines():
    """Each side's line through its points against numpy's eigen-decomposition of the weighted scatter matrix;
    a side with fewer than 3 usable points gives no lines at all."""
    from jointvision.markers.edge_model import _lines_of_sides

    rng = np.random.default_rng(4)
    n_sides, per_side = 8, 30
    side = np.repeat(np.arange(n_sides), per_side)
    angle = rng.uniform(0, np.pi, n_sides)[side]
    t = rng.uniform(-40, 40, side.size)
    origin = rng.uniform(0, 500, (n_sides, 2))[side]
    points = origin + t[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1) + rng.normal(0, 0.3, (side.size, 2))
    ok = rng.random(side.size) > 0.2
    w = rng.uniform(0.2, 3.0, side.size)
    lines = _lines_of_sides(points, side, ok, n_sides, w)
    for k in range(n_sides):
        sel = (side == k) & ok
        m = np.average(points[sel], axis=0, weights=w[sel])
        d = points[sel] - m
        scatter = (d * w[sel, None]).T @ d
        normal = np.linalg.eigh(scatter)[1][:, 0]  # the direction of least spread
        want = np.array([*normal, normal @ m])
        got = lines[k] * np.sign(lines[k][:2] @ normal)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * max(1.0, abs(want[2])))
    ok[side == 3] = False
    ok[np.flatnonzero(side == 3)[:2]] = True
    assert _lines_of_sides(points, side, ok, n_sides, w) is None


def test_profiles_are_read_by_bilinear_interpolation():
    """The compiled profile reader against scipy's linear interpolation (border pixels repeated), the mean over
    each profile's sub-profiles; a sample is usable inside the image with no saturated pixel among those the
    interpolation weighs, and its interpolation variance is t (1 - t) along each axis (projected on the
    profile) less 1/6."""
    from scipy.ndimage import map_coordinates

    from jointvision.markers.edge_model import SATURATED, _sample_profiles

    rng = np.random.default_rng(5)
    img = rng.uniform(0.0, 250.0, (40, 50)).astype(np.float32)
    img[rng.random(img.shape) < 0.03] = 255.0
    img[10, 20] = 255.0
    n_prof, group, n = 24, 3, 15
    sub = np.stack([rng.uniform(-3.0, 52.0, (n_prof, group)), rng.uniform(-3.0, 42.0, (n_prof, group))], -1)
    sub[0] = [[20.0, 10.0], [20.5, 10.0], [21.0, 10.0]]  # on the saturated pixel's row: at, halfway, one beyond
    angle = rng.uniform(0.0, 2.0 * np.pi, n_prof)
    nrm = np.stack([np.cos(angle), np.sin(angle)], 1)
    nrm[0] = [0.0, 1.0]
    offsets = np.sort(rng.uniform(-6.0, 6.0, (n_prof, n)), axis=1)
    offsets[0] = np.linspace(-7.0, 7.0, n)  # 0 among them
    prof, ok, sat, dvar = _sample_profiles(img, sub, nrm, offsets, SATURATED, True)

    x = sub[:, :, None, 0] + offsets[:, None, :] * nrm[:, None, None, 0]  # (P, group, N)
    y = sub[:, :, None, 1] + offsets[:, None, :] * nrm[:, None, None, 1]
    want = map_coordinates(img.astype(np.float64), [y.ravel(), x.ravel()], order=1, mode="nearest")
    np.testing.assert_allclose(prof, want.reshape(x.shape).mean(1), atol=1e-9)
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = x - fx, y - fy
    lit = np.zeros(x.shape, bool)
    for dx, dy, wgt in ((0, 0, (1 - tx) * (1 - ty)), (1, 0, tx * (1 - ty)), (0, 1, (1 - tx) * ty), (1, 1, tx * ty)):
        px = np.clip(fx + dx, 0, img.shape[1] - 1).astype(int)
        py = np.clip(fy + dy, 0, img.shape[0] - 1).astype(int)
        lit |= (img[py, px] >= SATURATED) & (wgt > 0)
    inside = (x >= 0) & (x <= img.shape[1] - 1) & (y >= 0) & (y <= img.shape[0] - 1)
    np.testing.assert_array_equal(sat, lit.any(1))
    np.testing.assert_array_equal(ok, inside.all(1) & ~lit.any(1))
    assert sat.any() and (~ok & ~sat).any() and ok.any()
    # profile 0 at offset 0: the sub-profile on the saturated pixel and the one halfway to the next are
    # saturated, so the sample is
    assert sat[0, n // 2] and not ok[0, n // 2]
    want_var = ((tx * (1 - tx)) * nrm[:, None, None, 0] ** 2 + (ty * (1 - ty)) * nrm[:, None, None, 1] ** 2).mean(1)
    np.testing.assert_allclose(dvar, want_var - 1.0 / 6.0, atol=1e-12)
    _, _, _, none = _sample_profiles(img, sub, nrm, offsets, SATURATED, False)
    assert none.size == 0
    # a camera's uint8 frame is read as it is, to the same values as its float copy, to the last bit
    grey = np.round(img).astype(np.uint8)
    for got, want in zip(_sample_profiles(grey, sub, nrm, offsets, SATURATED, True),
                         _sample_profiles(grey.astype(np.float32), sub, nrm, offsets, SATURATED, True), strict=True):
        np.testing.assert_array_equal(got, want)


def _windows_reference(sigma, inner_px, platform_px):
    """``_windows`` in whole-array numpy: the window of about 4 sigma each way, cut CLEAR sigma short of the
    first cell row the blur does not reach, and run PLATFORM_REACH sigma past a platform edge it may reach."""
    from jointvision.markers.edge_model import CLEAR, PLATFORM_REACH

    core = 4.0 * sigma + 2.0
    P = sigma.size
    K = 0 if inner_px is None else inner_px.shape[1]
    edges = np.zeros((P, 1 + K))
    lo = -core
    if K:
        clear = np.ones((P, K + 1), bool)
        clear[:, :K] = inner_px - (CLEAR + 3.0) * sigma[:, None] >= 1.0
        k = np.argmax(clear, axis=1)
        rows_px = np.empty((P, K + 2))
        rows_px[:, 0], rows_px[:, 1:-1], rows_px[:, -1] = 0.0, inner_px, np.inf
        ls, nx = rows_px[np.arange(P), k], rows_px[np.arange(P), k + 1]
        reach = np.minimum(np.where(k == 0, core, ls + CLEAR * sigma), nx - CLEAR * sigma)
        lo = -np.maximum(reach, ls)
        edges[:, 1:] = np.arange(K)[None, :] < k[:, None]
    hi = core
    if platform_px is not None:
        near = 0.6 * platform_px - CLEAR * sigma < core
        hi = np.where(near, platform_px + PLATFORM_REACH * sigma, np.minimum(core, 0.6 * platform_px - CLEAR * sigma))
        edges[:, 0] = near
    return lo, hi, edges


def test_model_windows_match_the_array_formulation():
    """The compiled windows (where each profile's model holds, which neighbouring edges it takes in) against
    the same rule in whole-array numpy, over blurs from sharp to far beyond the cell rows, with and without
    cell rows and platform edges, and with a distance that is not a number."""
    from jointvision.markers.edge_model import _windows

    rng = np.random.default_rng(8)
    P = 400
    sigma = rng.uniform(0.3, 12.0, P)
    inner = np.sort(rng.uniform(1.0, 60.0, (P, 3)), axis=1)
    plat = rng.uniform(2.0, 40.0, P)
    inner[3, 1], plat[5] = np.nan, np.nan
    for args in ((inner, plat), (inner, None), (None, plat), (None, None), (inner[:, :1], plat)):
        got, want = _windows(sigma, *args), _windows_reference(sigma, *args)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(np.broadcast_to(g, w.shape), w)
    lo, hi, edges = _windows(sigma, inner, plat)
    assert 0 < edges[:, 1:].sum() < edges[:, 1:].size and 0 < edges[:, 0].sum() < P  # every case is met


def test_neighbour_distances_follow_the_marker_homography():
    """The distances along each profile to the cell rows and the platform edge against OpenCV's homography of
    the unit square onto the marker (getPerspectiveTransform, perspectiveTransform): the profile's centre
    taken into the marker plane, moved outwards by each distance in marker sides, and back."""
    import cv2

    from jointvision.markers.edge_model import _SQUARE_OUT, _neighbour_distances

    rng = np.random.default_rng(9)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quads = np.stack([square * 80 + [100, 60] + rng.normal(0, 6, (4, 2)) for _ in range(2)])
    mk = np.repeat([0, 1], 12)
    side = np.tile(np.repeat(np.arange(4), 3), 2)
    t = np.tile([0.25, 0.5, 0.75], 8)
    a, b = quads[mk, side], quads[mk, (side + 1) % 4]
    centres = a + t[:, None] * (b - a)
    ang = rng.uniform(0, 2 * np.pi, mk.size)
    normals = np.stack([np.cos(ang), np.sin(ang)], 1)
    deltas = np.array([-1 / 6, -2 / 6, 1 / 9])
    q_out = _SQUARE_OUT[side]
    got = _neighbour_distances(quads, mk, centres, normals, deltas, q_out)
    for p in range(mk.size):
        H = cv2.getPerspectiveTransform(square.astype(np.float32), quads[mk[p]].astype(np.float32))
        uv = cv2.perspectiveTransform(centres[p][None, None], np.linalg.inv(H))[0, 0]
        xy = cv2.perspectiveTransform((uv + deltas[:, None] * q_out[p])[None], H)[0]
        np.testing.assert_allclose(got[p], (xy - centres[p]) @ normals[p], atol=5e-6)  # float32 in OpenCV


@pytest.mark.parametrize("ramp", [0, 1])
def test_gauss_newton_system_is_the_projected_jacobian(ramp):
    """The compiled model columns and Gauss-Newton system (variable projection) against a numpy reference: the
    model's derivatives by (e, sigma, mu) at fixed levels by central differences (scipy's normal distribution
    function), projected off the levels' span in the weighted least-squares sense, give A = J' W J and
    g = J' W y; the levels are the weighted least-squares ones."""
    from jointvision.markers.edge_model import _eliminate_levels, _model_gram, _model_step

    rng = np.random.default_rng(7)
    n_prof, n = 5, 40
    offsets = np.linspace(-12.0, 14.0, n)
    e = rng.uniform(-0.5, 0.5, n_prof)
    S = e[:, None] + offsets[None, :]
    sigma, kappa = 1.3, rng.uniform(0.8, 1.0, n_prof)
    M, mu = rng.uniform(5.0, 7.0, n_prof), 1.1
    inner = rng.uniform(8.0, 10.0, n_prof)
    y = rng.normal(100.0, 30.0, (n_prof, n))
    W = (rng.random((n_prof, n)) > 0.1).astype(float)
    on = np.ones((n_prof, 3))
    plat_k, span = 1, float(offsets[-1] - offsets[0])
    ramp_on = np.full(n_prof, float(ramp))
    nb = 2 + 3 + ramp

    def basis(e, sigma, mu):
        """The levels' basis (P, nb, N) in numpy: background, the edge, the platform edge, the cell row, ramp."""
        sp = sigma / kappa
        x = S - e[:, None]
        cols = [np.ones_like(S), np.broadcast_to(offsets / span, S.shape)]
        zs = [x / sp[:, None], (x - (M * mu)[:, None]) / sp[:, None], (x + inner[:, None]) / sp[:, None]]
        cols += [ndtr(z) for z in zs]
        if ramp:
            z = zs[1]
            cols.append(sp[:, None] * (z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)) / span)
        return np.stack(cols, 1)

    dist = np.stack([np.zeros(n_prof), M * mu, -inner])
    ridge = np.full((n_prof, nb), 1e-12)
    ydev = y - (y * W).sum(1, keepdims=True) / W.sum(1, keepdims=True)
    F, z, phi, gram = _model_gram(S, e, dist, sigma / kappa, np.zeros((0, 0)), on, ramp_on, plat_k, ramp, offsets,
                                  span, ydev, W, ridge)
    B = basis(e, sigma, mu)
    np.testing.assert_allclose(F[:, :nb], B, atol=2e-7)  # the normal distribution function to 1.5e-7
    G, a_t = _eliminate_levels(gram, 2, 3 + ramp, np.zeros(n_prof), np.zeros(n_prof))
    A, g = _model_step(F, z, phi, np.zeros((0, 0)), a_t, on, ramp_on, plat_k, ramp, kappa, sigma / kappa, M, span,
                       True, W, G)
    h = 1e-5
    for p in range(n_prof):
        Bp, w = B[p].T, W[p]
        lev = np.linalg.lstsq(Bp * np.sqrt(w)[:, None], ydev[p] * np.sqrt(w), rcond=None)[0]
        np.testing.assert_allclose(a_t[:, p], lev[2:], rtol=1e-5, atol=1e-6 * np.abs(lev).max())

        def model(de=0.0, ds=0.0, dm=0.0, p=p, lev=lev):
            return basis(e + de * (np.arange(n_prof) == p), sigma + ds, mu + dm)[p].T @ lev

        J = np.stack([(model(de=h) - model(de=-h)) / (2 * h), (model(ds=h) - model(ds=-h)) / (2 * h),
                      (model(dm=h) - model(dm=-h)) / (2 * h)], 1)
        proj = Bp @ np.linalg.solve(Bp.T @ (Bp * w[:, None]), (Bp * w[:, None]).T)
        Jp = J - proj @ J
        np.testing.assert_allclose(A[p], Jp.T @ (Jp * w[:, None]), rtol=2e-4, atol=1e-6 * np.abs(A[p]).max())
        np.testing.assert_allclose(g[p], Jp.T @ (w * ydev[p]), rtol=2e-4, atol=1e-4 * np.abs(g[p]).max())
