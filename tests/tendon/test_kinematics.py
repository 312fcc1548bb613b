"""Tests for jointvision.tendon (the derived and the calibrated model)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from jointvision.errors import ConfigError
from jointvision.tendon.fit import CalibratedModel, LinearFit, fit_line, load_calibrated, save_calibrated
from jointvision.tendon.model import Servo, TendonGeometry, TendonJoint, f_deg, f_inverse_mm, g_deg, g_inverse_mm

GEOMETRIES = [
    TendonGeometry(5.0, 7.0, 6.0),
    TendonGeometry(7.0, 5.0, 6.0),
    TendonGeometry(4.0, 4.0, 5.0),
    TendonGeometry(3.0, 9.0, 2.0),
    TendonGeometry(10.0, 10.0, 0.5),
]
IDS = [f"l1={g.l1_mm},l2={g.l2_mm},D={g.diameter_mm}" for g in GEOMETRIES]


@pytest.fixture
def joint() -> TendonJoint:
    return TendonJoint(
        geometry=TendonGeometry(5.0, 7.0, 6.0),
        motor1=Servo(moment_arm_mm=5.0, taut_deg=10.0),
        motor2=Servo(moment_arm_mm=4.0, taut_deg=-5.0),
    )


# ---------------------------------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------------------------------


def test_derived_quantities() -> None:
    g = TendonGeometry(5.0, 7.0, 6.0)
    assert g.l == 12.0
    assert g.l_be == pytest.approx(math.sqrt(25 + 9), rel=1e-15)
    assert g.l_bd == pytest.approx(math.sqrt(49 + 9), rel=1e-15)
    assert g.alpha_rad == pytest.approx(math.atan(3 / 5), rel=1e-15)
    assert g.beta_rad == pytest.approx(math.atan(3 / 7), rel=1e-15)
    assert g.f_max_dl_mm == pytest.approx(g.l - abs(g.l_be - g.l_bd), rel=1e-14)
    assert g.g_max_dl_mm == pytest.approx(g.l_be + g.l_bd - g.l, rel=1e-12)
    # rest angle E B Dp from the triangle equals pi - alpha - beta
    assert g.rest_angle_rad == pytest.approx(math.pi - g.alpha_rad - g.beta_rad, abs=1e-14)
    assert g.max_angle_deg == pytest.approx(math.degrees(g.alpha_rad + g.beta_rad), abs=1e-12)
    # user-given l equal to l1 + l2 is accepted
    assert TendonGeometry(5.0, 7.0, 6.0, l_mm=12.0 * (1 + 5e-7)).l == 12.0


@pytest.mark.parametrize("geom", GEOMETRIES, ids=IDS)
def test_zero_and_monotone(geom: TendonGeometry) -> None:
    assert f_deg(geom, 0.0) == 0.0
    assert g_deg(geom, 0.0) == 0.0
    assert f_inverse_mm(geom, 0.0) == 0.0
    assert g_inverse_mm(geom, 0.0) == 0.0
    df = np.linspace(0.0, geom.f_max_dl_mm, 20001)
    dg = np.linspace(0.0, geom.g_max_dl_mm, 20001)
    assert np.all(np.diff(f_deg(geom, df)) > 0.0)
    assert np.all(np.diff(g_deg(geom, dg)) > 0.0)
    # range ends (measured 1.4e-14 deg apart)
    assert f_deg(geom, geom.f_max_dl_mm) == pytest.approx(180.0 - math.degrees(geom.alpha_rad + geom.beta_rad),
                                                          abs=1e-12)
    assert g_deg(geom, geom.g_max_dl_mm) == pytest.approx(math.degrees(geom.alpha_rad + geom.beta_rad), abs=1e-12)


@pytest.mark.parametrize("geom", GEOMETRIES, ids=IDS)
def test_matches_arccos_formulas(geom: TendonGeometry) -> None:
    """The stable half-angle form equals the law-of-cosines formulas of the model."""
    a, b, l_ = geom.l_be, geom.l_bd, geom.l
    alpha, beta = geom.alpha_rad, geom.beta_rad
    d = np.linspace(0.0, geom.f_max_dl_mm, 101)[1:-1]
    gamma = np.arccos((a**2 + b**2 - (l_ - d) ** 2) / (2 * a * b))
    # measured up to 2.1e-13 (f) and 6.3e-13 deg (g): rounding, the arccos's near its ends
    np.testing.assert_allclose(f_deg(geom, d), np.degrees(np.pi - (alpha + beta + gamma)), atol=1e-11)
    d = np.linspace(0.0, geom.g_max_dl_mm, 101)[1:-1]
    gamma = np.arccos((a**2 + b**2 - (l_ + d) ** 2) / (2 * a * b))
    psi = np.pi - (alpha + gamma)
    np.testing.assert_allclose(g_deg(geom, d), np.degrees(beta - psi), atol=1e-11)


@pytest.mark.parametrize("geom", GEOMETRIES, ids=IDS)
def test_inverse_round_trip(geom: TendonGeometry) -> None:
    # measured: up to 1.4e-11 (f) and 2.2e-11 deg (g) on the angle, 3.6e-16 l on dL
    a = np.linspace(0.0, geom.f_max_angle_deg, 20001)
    np.testing.assert_allclose(f_deg(geom, f_inverse_mm(geom, a)), a, rtol=0, atol=1e-10)
    a = np.linspace(0.0, geom.g_max_angle_deg, 20001)
    np.testing.assert_allclose(g_deg(geom, g_inverse_mm(geom, a)), a, rtol=0, atol=1e-10)
    # and the other way round on dL
    d = np.linspace(0.0, geom.f_max_dl_mm, 2001)
    np.testing.assert_allclose(f_inverse_mm(geom, f_deg(geom, d)), d, rtol=0, atol=1e-13 * geom.l)
    d = np.linspace(0.0, geom.g_max_dl_mm, 2001)
    np.testing.assert_allclose(g_inverse_mm(geom, g_deg(geom, d)), d, rtol=0, atol=1e-13 * geom.l)
    # negative angles use the magnitude; scalars stay scalars
    assert f_inverse_mm(geom, -10.0) == f_inverse_mm(geom, 10.0)
    assert isinstance(f_deg(geom, 0.1), float)
    assert isinstance(g_inverse_mm(geom, 1.0), float)


def _rot(theta_rad: float, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


@pytest.mark.parametrize("geom", GEOMETRIES, ids=IDS)
def test_against_rotated_points(geom: TendonGeometry) -> None:
    """Independent check: rotate the distal link's tendon points about B and measure the chords."""
    h = geom.diameter_mm / 2
    e_in, dp_in = np.array([-geom.l1_mm, h]), np.array([geom.l2_mm, h])  # inside tendon for theta > 0
    e_out, dp_out = np.array([-geom.l1_mm, -h]), np.array([geom.l2_mm, -h])  # outside tendon
    assert np.linalg.norm(dp_in - e_in) == pytest.approx(geom.l, rel=1e-15)
    assert np.linalg.norm(e_in) == pytest.approx(geom.l_be, rel=1e-15)
    assert np.linalg.norm(dp_in) == pytest.approx(geom.l_bd, rel=1e-15)
    for theta_deg in np.linspace(0.0, geom.max_angle_deg, 97):
        th = math.radians(theta_deg)
        chord_in = float(np.linalg.norm(_rot(th, dp_in) - e_in))
        chord_out = float(np.linalg.norm(_rot(th, dp_out) - e_out))
        # measured up to 5.6e-15 mm
        assert f_inverse_mm(geom, theta_deg) == pytest.approx(geom.l - chord_in, abs=1e-12)
        assert g_inverse_mm(geom, theta_deg) == pytest.approx(chord_out - geom.l, abs=1e-12)
        # by symmetry, a negative rotation swaps the roles of the two tendons
        chord_in_neg = float(np.linalg.norm(_rot(-th, dp_out) - e_out))
        assert f_inverse_mm(geom, -theta_deg) == pytest.approx(geom.l - chord_in_neg, abs=1e-12)


def test_invalid_geometry_and_ranges() -> None:
    with pytest.raises(ConfigError, match=r"l_mm = 13 mm is inconsistent.*12 mm"):
        TendonGeometry(5.0, 7.0, 6.0, l_mm=13.0)
    with pytest.raises(ConfigError, match="l1_mm"):
        TendonGeometry(-1.0, 7.0, 6.0)
    with pytest.raises(ConfigError, match="diameter_mm"):
        TendonGeometry(1.0, 7.0, float("nan"))
    g = TendonGeometry(5.0, 7.0, 6.0)
    with pytest.raises(ConfigError, match=r"dL = -0.1 mm .*valid range.*\[0, 10\.2.*\] mm"):
        f_deg(g, -0.1)
    with pytest.raises(ConfigError, match=r"dL = 11 mm .*valid range"):
        f_deg(g, np.array([1.0, 11.0]))
    with pytest.raises(ConfigError, match=r"dL = 1.5 mm .*valid range.*\[0, 1\.44.*\] mm"):
        g_deg(g, 1.5)
    with pytest.raises(ConfigError, match=r"dL = -1e-06 mm"):
        g_deg(g, -1e-6)
    with pytest.raises(ConfigError, match=r"\|angle\| = 130 deg .*\[0, 125\.8.*\] deg"):
        f_inverse_mm(g, 130.0)
    with pytest.raises(ConfigError, match=r"\|angle\| = 60 deg .*\[0, 54\.16.*\] deg"):
        g_inverse_mm(g, -60.0)


# ---------------------------------------------------------------------------------------------------------------------
# joint
# ---------------------------------------------------------------------------------------------------------------------


def test_sign_convention(joint: TendonJoint) -> None:
    m1, m2 = joint.motor1, joint.motor2
    assert joint.angle_deg(1, m1.taut_deg + 20.0, "out") < 0.0
    assert joint.angle_deg(2, m2.taut_deg + 20.0, "out") > 0.0
    assert joint.angle_deg(1, m1.taut_deg - 10.0, "back") > 0.0
    assert joint.angle_deg(2, m2.taut_deg - 10.0, "back") < 0.0
    assert joint.angle_deg(1, m1.taut_deg, "out") == 0.0
    assert joint.angle_deg(2, m2.taut_deg, "back") == 0.0
    # dL = r * phi
    dl = m2.moment_arm_mm * math.radians(20.0)
    assert joint.angle_deg(2, m2.taut_deg + 20.0, "out") == pytest.approx(f_deg(joint.geometry, dl), abs=1e-12)
    s1, s2 = joint.servo_deg(-25.0)
    assert s1 > m1.taut_deg and s2 < m2.taut_deg
    s1, s2 = joint.servo_deg(25.0)
    assert s1 < m1.taut_deg and s2 > m2.taut_deg
    assert joint.servo_deg(0.0) == (m1.taut_deg, m2.taut_deg)


def test_out_and_back_continuity(joint: TendonJoint) -> None:
    target = 35.0
    s1_end, s2_end = joint.servo_deg(target)
    # turnaround: motor 2 (out) and motor 1 (back) agree (measured to 1.4e-14 deg; 3.6e-14 below)
    assert joint.angle_deg(2, s2_end, "out") == pytest.approx(target, abs=1e-12)
    assert joint.angle_deg(1, s1_end, "back") == pytest.approx(target, abs=1e-12)
    # mean -> +35 with motor 2 pulling
    s2 = np.linspace(joint.motor2.taut_deg, s2_end, 400)
    out = np.array([joint.angle_deg(2, s, "out") for s in s2])
    # +35 -> mean with motor 1 pulling (its paid-out length shrinks to 0)
    s1 = np.linspace(s1_end, joint.motor1.taut_deg, 400)
    back = np.array([joint.angle_deg(1, s, "back") for s in s1])
    traj = np.concatenate([out, back])
    assert traj[0] == 0.0 and traj[-1] == 0.0
    assert out[-1] == pytest.approx(back[0], abs=1e-12)
    assert np.all(np.diff(out) > 0) and np.all(np.diff(back) < 0)
    assert np.max(np.abs(np.diff(traj))) < 0.35  # no jump anywhere (uniform step ~35/400 deg; measured 0.16)
    # the other motor, commanded by servo_deg, keeps its tendon taut along the whole path
    for theta in out[1:]:
        c1, c2 = joint.servo_deg(theta)
        assert joint.angle_deg(1, c1, "back") == pytest.approx(theta, abs=1e-12)
        assert joint.angle_deg(2, c2, "out") == pytest.approx(theta, abs=1e-12)


def test_mirror_negative(joint: TendonJoint) -> None:
    s1, s2 = joint.servo_deg(-30.0)
    assert joint.angle_deg(1, s1, "out") == pytest.approx(-30.0, abs=1e-12)  # measured 7e-15
    assert joint.angle_deg(2, s2, "back") == pytest.approx(-30.0, abs=1e-12)


def test_joint_errors(joint: TendonJoint) -> None:
    with pytest.raises(ConfigError, match=r"dL = -.* mm for 'out'.*>= 0 mm"):
        joint.angle_deg(1, joint.motor1.taut_deg - 1.0, "out")
    with pytest.raises(ConfigError, match=r"for 'back'.*>= 0 mm"):
        joint.angle_deg(2, joint.motor2.taut_deg + 1.0, "back")
    with pytest.raises(ConfigError, match="direction"):
        joint.angle_deg(1, 20.0, "forward")
    with pytest.raises(ConfigError, match="motor must be 1 or 2"):
        joint.angle_deg(3, 20.0, "out")
    with pytest.raises(ConfigError, match=r"\|angle\| = 60 deg"):
        joint.servo_deg(60.0)
    limited = TendonJoint(joint.geometry, joint.motor1, joint.motor2, theta_max_deg=30.0)
    with pytest.raises(ConfigError, match=r"joint angle 31 deg is outside the mechanical limit \[-30, 30\] deg"):
        limited.servo_deg(31.0)
    s2 = joint.servo_deg(35.0)[1]
    with pytest.raises(ConfigError, match="mechanical limit"):
        limited.angle_deg(2, s2, "out")
    with pytest.raises(ConfigError, match="exceeds the geometric limit"):
        TendonJoint(joint.geometry, joint.motor1, joint.motor2, theta_max_deg=80.0)
    with pytest.raises(ConfigError, match="moment_arm_mm"):
        Servo(moment_arm_mm=0.0)


def test_active_motor(joint: TendonJoint) -> None:
    assert joint.active_motor(0, 20) == (2, "out")
    assert joint.active_motor(20, 30) == (2, "out")
    assert joint.active_motor(30, 5) == (1, "back")
    assert joint.active_motor(5, 0) == (1, "back")
    assert joint.active_motor(0, -10) == (1, "out")
    assert joint.active_motor(-10, -20) == (1, "out")
    assert joint.active_motor(-20, -5) == (2, "back")
    assert joint.active_motor(-5, 0) == (2, "back")
    with pytest.raises(ConfigError, match="crosses 0 deg"):
        joint.active_motor(20, -15)
    with pytest.raises(ConfigError, match="zero length"):
        joint.active_motor(10, 10)


def test_command_sequence(joint: TendonJoint) -> None:
    cmds = joint.command_sequence([20.0, -15.0, 0.0])
    assert [(c.target_deg, c.motor, c.direction) for c in cmds] == [
        (20.0, 2, "out"),
        (0.0, 1, "back"),
        (-15.0, 1, "out"),
        (0.0, 2, "back"),
    ]
    for c in cmds:
        assert (c.servo1_deg, c.servo2_deg) == joint.servo_deg(c.target_deg)
        assert c.dl1_mm == pytest.approx(joint.motor1.moment_arm_mm * math.radians(c.servo1_deg - 10.0), abs=1e-12)
        assert c.dl2_mm == pytest.approx(joint.motor2.moment_arm_mm * math.radians(c.servo2_deg + 5.0), abs=1e-12)
    assert cmds[0].dl2_mm == pytest.approx(f_inverse_mm(joint.geometry, 20.0), abs=1e-12)
    assert cmds[0].dl1_mm == pytest.approx(-g_inverse_mm(joint.geometry, 20.0), abs=1e-12)
    # starting elsewhere, repeated targets are skipped
    cmds = joint.command_sequence([-10.0, -10.0, 5.0], start_deg=-20.0)
    assert [(c.target_deg, c.motor, c.direction) for c in cmds] == [
        (-10.0, 2, "back"),
        (0.0, 2, "back"),
        (5.0, 2, "out"),
    ]


# ---------------------------------------------------------------------------------------------------------------------
# linear fit
# ---------------------------------------------------------------------------------------------------------------------


def test_fit_against_linregress() -> None:
    rng = np.random.default_rng(1)
    x = np.linspace(0.0, 3.0, 15)
    y = 12.0 * x - 0.7 + rng.normal(0.0, 0.4, x.size)
    fit = fit_line(x, y)
    ref = stats.linregress(x, y)
    assert fit.slope == pytest.approx(ref.slope, rel=1e-12)
    assert fit.intercept == pytest.approx(ref.intercept, rel=1e-12)
    assert fit.r2 == pytest.approx(ref.rvalue**2, rel=1e-12)
    assert fit.slope_se == pytest.approx(ref.stderr, rel=1e-12)  # measured 7.6e-13
    assert fit.intercept_se == pytest.approx(ref.intercept_stderr, rel=1e-12)
    assert fit.n == 15 and fit.x_name == "dl_mm" and fit.y_name == "angle_deg"

    # bands against a direct numpy computation
    xq = np.array([-1.0, 0.0, 1.3, 3.0, 5.0])
    a_mat = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    resid = y - a_mat @ coef
    s2 = resid @ resid / (x.size - 2)
    cov = s2 * np.linalg.inv(a_mat.T @ a_mat)
    aq = np.column_stack([np.ones_like(xq), xq])
    se_mean = np.sqrt(np.einsum("ij,jk,ik->i", aq, cov, aq))
    se_new = np.sqrt(se_mean**2 + s2)
    t = stats.t.ppf(0.975, x.size - 2)
    yq = aq @ coef
    lo, hi = fit.confidence_band(xq)
    np.testing.assert_allclose(lo, yq - t * se_mean, rtol=1e-10)
    np.testing.assert_allclose(hi, yq + t * se_mean, rtol=1e-10)
    lo, hi = fit.prediction_band(xq)
    np.testing.assert_allclose(lo, yq - t * se_new, rtol=1e-10)
    np.testing.assert_allclose(hi, yq + t * se_new, rtol=1e-10)
    np.testing.assert_allclose(fit.inverse(fit.predict(xq)), xq, rtol=1e-12, atol=1e-12)


def test_confidence_band_coverage() -> None:
    rng = np.random.default_rng(20240611)
    x = np.linspace(0.0, 2.0, 8)
    slope, intercept, sigma, x0 = 15.0, 1.0, 0.8, 1.7
    truth = slope * x0 + intercept
    hits = 0
    n_sets = 2000
    for _ in range(n_sets):
        fit = fit_line(x, slope * x + intercept + rng.normal(0.0, sigma, x.size))
        lo, hi = fit.confidence_band(x0)
        hits += bool(lo <= truth <= hi)
    assert 0.93 <= hits / n_sets <= 0.97  # measured 0.965


def test_fit_errors() -> None:
    with pytest.raises(ConfigError, match="at least 3 points"):
        fit_line([0.0, 1.0], [0.0, 1.0])
    with pytest.raises(ConfigError, match="constant"):
        fit_line([1.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ConfigError, match="same length"):
        fit_line([0.0, 1.0, 2.0], [0.0, 1.0])
    flat = fit_line([0.0, 1.0, 2.0], [3.0, 3.0, 3.0])
    with pytest.raises(ConfigError, match="slope is 0"):
        flat.inverse(1.0)


# ---------------------------------------------------------------------------------------------------------------------
# calibrated model
# ---------------------------------------------------------------------------------------------------------------------


def _model() -> CalibratedModel:
    rng = np.random.default_rng(3)
    fits = {}
    for motor, sign in ((1, -1.0), (2, 1.0)):
        for direction, k in (("out", 9.0), ("back", -30.0)):
            x = np.linspace(0.0, 1.2, 10)
            s = sign if direction == "out" else -sign
            fits[(motor, direction)] = fit_line(x, s * abs(k) * x + rng.normal(0, 0.2, x.size))
    return CalibratedModel(fits)


def test_calibrated_round_trip(tmp_path: Path) -> None:
    model = _model()
    path = tmp_path / "calib.toml"
    save_calibrated(model, path)
    loaded = load_calibrated(path)
    assert loaded == model
    for (motor, direction), fit in model.fits.items():
        x = 0.37
        y = loaded.angle_deg(motor, x, direction)
        assert y == fit.predict(x)
        assert loaded.dl_mm(motor, y, direction) == pytest.approx(x, abs=1e-12)
    assert model.angle_deg(1, 1.0, "out") < 0 < model.angle_deg(2, 1.0, "out")
    with pytest.raises(ConfigError, match="no calibration"):
        CalibratedModel({(1, "out"): model.fits[(1, "out")]}).angle_deg(2, 0.5, "out")


def test_calibrated_malformed(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("this is = = not toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_calibrated(path)
    path.write_text('format = "something else"\nversion = 1\n')
    with pytest.raises(ConfigError, match="'format' must be"):
        load_calibrated(path)
    save_calibrated(_model(), path)
    text = path.read_text()
    path.write_text(text.replace("motor = 2", "motor = 3", 1))
    with pytest.raises(ConfigError, match=r"field 'fit\[\d\]\.motor' must be <= 2, got 3"):
        load_calibrated(path)
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("slope")))
    with pytest.raises(ConfigError, match=r"field 'fit\[0\]\.slope' is missing"):
        load_calibrated(path)
    path.write_text(text.replace("n = 10", 'n = "ten"', 1))
    with pytest.raises(ConfigError, match=r"field 'fit\[0\]\.n' must be a whole number"):
        load_calibrated(path)
    with pytest.raises(ConfigError, match="direction"):
        CalibratedModel({(1, "sideways"): _model().fits[(1, "out")]})


def test_fit_type_is_dataclass() -> None:
    fit = fit_line([0, 1, 2, 3], [0, 2, 4, 7])
    assert isinstance(fit, LinearFit)
    assert 0 < fit.r2 <= 1
