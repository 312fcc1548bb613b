"""The validation experiments of the reference work: discretized angles and continuous motion, every
method joined with the gold standard, tables, plots and the report."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, MeasurementError
from ..files import shown
from ..tendon.fit import CalibratedModel, LinearFit, fit_line
from ..tendon.model import TendonJoint
from .drawn import read_lines_csv, svg_angle_deg
from .em import EmAngles, em_joint_angles, read_em_csv
from .report import figure_png
from .stats import LagResult, compare_in_time, error_stats, estimate_lag, precision_by_hold, resample

REQUIRED_PROTOCOL = ("step", "target_deg", "motor", "direction", "servo1_deg", "servo2_deg", "dl_mm", "t_start_s",
                     "t_end_s")


def _read_csv(path: Path, what: str, required: tuple[str, ...]) -> list[dict[str, str]]:
    if not path.is_file():
        raise ConfigError(f"{what} {path} does not exist")
    try:
        with path.open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, csv.Error, UnicodeError) as exc:
        raise ConfigError(f"{what} {path} cannot be read ({exc})") from None
    if not rows:
        raise ConfigError(f"{what} {path} is empty")
    missing = [c for c in required if c not in rows[0]]
    if missing:
        raise ConfigError(f"{what} {path} lacks the column(s) {', '.join(missing)}")
    return rows


def _f(v: str | None) -> float:
    try:
        return float(v) if v not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _number(path: Path, line: int, column: str, text: str | None, finite: bool = True) -> float:
    try:
        v = float(text) if text is not None else math.nan
    except ValueError:
        v = math.nan
    if finite and not math.isfinite(v):
        raise ConfigError(f"{path}: line {line}: column '{column}' must be a finite number, got {text!r}")
    return v


#: the pulling motor of a protocol step: 1 or 2, 0 for the zero hold
PROTOCOL_MOTORS = (0, 1, 2)
PROTOCOL_DIRECTIONS = ("zero", "out", "back")


def read_protocol(path: str | Path) -> list[dict[str, object]]:
    """The protocol CSV, one row per held angle; every value is checked (ConfigError naming line and column)."""
    path = Path(path)
    rows = _read_csv(path, "protocol", REQUIRED_PROTOCOL)
    out = []
    for line, r in enumerate(rows, start=2):
        d: dict[str, object] = {k: _number(path, line, k, r[k]) for k in REQUIRED_PROTOCOL
                                if k not in ("direction", "step", "motor")}
        step, motor = _number(path, line, "step", r["step"]), _number(path, line, "motor", r["motor"])
        if step != int(step) or motor not in PROTOCOL_MOTORS:
            raise ConfigError(f"{path}: line {line}: 'step' must be a whole number and 'motor' one of 0, 1, 2 "
                              f"(got {r['step']!r}, {r['motor']!r})")
        d["step"], d["motor"] = int(step), int(motor)
        d["direction"] = (r["direction"] or "").strip()
        if d["direction"] not in PROTOCOL_DIRECTIONS:
            raise ConfigError(f"{path}: line {line}: 'direction' must be zero, out or back, got {r['direction']!r}")
        if (d["direction"] == "zero") != (d["motor"] == 0):
            raise ConfigError(f"{path}: line {line}: the zero hold has motor 0, and only it")
        d["svg"] = (r.get("svg") or "").strip()
        d["line"] = line
        if not d["t_start_s"] < d["t_end_s"]:
            raise ConfigError(f"{path}: line {line}: t_start_s must be before t_end_s")
        out.append(d)
    return out


def read_vision(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, angle_deg) of a CSV written by 'jointvision track' (frames without an angle are NaN)."""
    rows = _read_csv(Path(path), "vision CSV", ("t_s", "angle_deg"))
    t = np.array([_f(r["t_s"]) for r in rows])
    a = np.array([_f(r["angle_deg"]) for r in rows])
    good = np.isfinite(t)
    back = np.flatnonzero(np.diff(t[good]) < 0)
    if back.size:
        line = int(np.flatnonzero(good)[back[0] + 1]) + 2
        raise ConfigError(f"{path}: t_s goes back in time at line {line}: not one recording of 'jointvision track'")
    return t, a


@dataclass
class DiscreteResult:
    """``steps``: one row per hold; ``errors``: the error table (the zero hold left out: it is the EM's
    reference; the calibrated model twice: ``CALIBRATED_FIT`` on the holds it was fitted to, and
    ``CALIBRATED_HELD_OUT`` on each hold left out of its fit; ``scored_on`` says which);
    ``precision``: one row per hold (the spread of its readings); ``hysteresis``: one row per
    target visited more than once (the difference between the visits); ``fits``: the calibrated model fitted
    to the gold standard; ``fits_by_reference``: fitted to each reference (EM, vision) as the reference work
    does."""

    steps: list[dict[str, object]]
    readings: list[dict[str, object]]
    errors: list[dict[str, object]]
    precision: list[dict[str, object]]
    fits: dict[tuple[int, str], LinearFit] = field(default_factory=dict)
    gold: str = "em"
    notes: list[str] = field(default_factory=list)
    hysteresis: list[dict[str, object]] = field(default_factory=list)
    fits_by_reference: dict[str, dict[tuple[int, str], LinearFit]] = field(default_factory=dict)
    written: list[Path] = field(default_factory=list)  # the report's files, once written


def _inside(folder: Path, relative: str) -> Path:
    """``folder / relative``, refused when it leads out of ``folder`` (an absolute path, '..')."""
    try:
        base = Path(folder).resolve()
        path = (base / relative).resolve()
    except (OSError, RuntimeError, ValueError):  # a NUL byte, a symlink loop
        raise ConfigError(f"the protocol's svg path {shown(relative)} cannot be a file name") from None
    if not path.is_relative_to(base):
        raise ConfigError(f"the protocol's svg path {relative!r} leads outside --svg-dir {folder}")
    return path


def _window(t: np.ndarray, v: np.ndarray, t0: float, t1: float) -> np.ndarray:
    m = (t >= t0) & (t < t1) & np.isfinite(v)
    return v[m]


def _steps_list(steps: list[str], limit: int = 10) -> str:
    return ", ".join(steps[:limit]) + (" ..." if len(steps) > limit else "")


def _check_dl_sign(path: Path, protocol: list[dict[str, object]]) -> None:
    """dl_mm is r (servo - taut) of the pulling motor in both directions: >= 0 'out' (pulled in), <= 0 'back'
    (still paid out); the other convention (a positive 'back' dL, as g is written) is refused by name."""
    for p in protocol:
        dl = float(p["dl_mm"])
        if (p["direction"] == "out" and dl < -1e-9) or (p["direction"] == "back" and dl > 1e-9):
            raise ConfigError(
                f"{path}: line {p['line']}: dl_mm {dl:g} of a '{p['direction']}' step: dl_mm is the pulling motor's "
                "tendon change r (servo - taut), >= 0 for 'out' and <= 0 for 'back'")


def fit_regimes(steps: list[dict[str, object]], values: np.ndarray) -> dict[tuple[int, str], LinearFit]:
    """A line per (motor, direction) from the pulling motor's dl_mm to ``values`` (one per step): the holds
    measured, nothing else (no artificial point at the origin); regimes with fewer than 3 holds are left out."""
    fits: dict[tuple[int, str], LinearFit] = {}
    for key in sorted({(int(s["motor"]), str(s["direction"])) for s in steps if s["direction"] in ("out", "back")}):
        sel = [i for i, s in enumerate(steps) if (s["motor"], s["direction"]) == key and math.isfinite(values[i])]
        x = np.array([float(steps[i]["dl_mm"]) for i in sel])
        if len(sel) >= 3 and np.ptp(x) > 0:
            fits[key] = fit_line(x, np.array([values[i] for i in sel]))
    return fits


#: the error table's names of the calibrated model: scored on the holds it was fitted to (a fit, not a
#: validation), and scored on each hold with the line fitted to the other holds of its regime (a validation)
CALIBRATED_FIT = "calibrated model (fit)"
CALIBRATED_HELD_OUT = "calibrated model (leave-one-hold-out)"


def leave_one_hold_out(steps: list[dict[str, object]], values: np.ndarray) -> np.ndarray:
    """Per step, the calibrated model's angle from the line of its (motor, direction) fitted to ``values`` of
    the other holds of that regime, the step itself left out: a prediction of a hold the line has not seen.
    NaN where fewer than 3 other holds remain (or the zero hold, which no regime holds)."""
    out = np.full(len(steps), math.nan)
    for i, s in enumerate(steps):
        key = (s["motor"], s["direction"])
        if s["direction"] not in ("out", "back"):
            continue
        sel = [j for j, t in enumerate(steps) if j != i and (t["motor"], t["direction"]) == key
               and math.isfinite(values[j])]
        x = np.array([float(steps[j]["dl_mm"]) for j in sel])
        if len(sel) >= 3 and np.ptp(x) > 0:
            out[i] = float(fit_line(x, np.array([values[j] for j in sel])).predict(float(s["dl_mm"])))
    return out


def hysteresis_table(steps: list[dict[str, object]]) -> list[dict[str, object]]:
    """Per target angle visited more than once: the visits (step:direction) and the spread of their means
    (max - min, deg), for vision and EM; where one visit came 'out' and one 'back', back - out as well."""
    rows = []
    targets = sorted({float(s["target_deg"]) for s in steps})
    for tgt in targets:
        visits = [s for s in steps if float(s["target_deg"]) == tgt]
        if len(visits) < 2:
            continue
        row: dict[str, object] = {"target_deg": tgt, "visits": len(visits),
                                  "steps": " ".join(f"{s['step']}:{s['direction']}" for s in visits)}
        for col, name in (("vision_mean_deg", "vision"), ("em_mean_deg", "em")):
            if col not in visits[0]:
                continue
            v = np.array([float(s[col]) for s in visits])
            v = v[np.isfinite(v)]
            row[f"{name}_spread_deg"] = float(v.max() - v.min()) if v.size > 1 else math.nan
            outs = [float(s[col]) for s in visits if s["direction"] == "out"]
            backs = [float(s[col]) for s in visits if s["direction"] == "back"]
            row[f"{name}_back_minus_out_deg"] = (float(np.mean(backs) - np.mean(outs)) if outs and backs
                                                 else math.nan)
        rows.append(row)
    return rows


def analyze_discrete(
    protocol_path: Path, vision_path: Path, em_path: Path | None = None, em_tools: tuple[str, str] = ("1", "2"),
    em_axis: np.ndarray | None = None, tendon: TendonJoint | None = None, svg_dir: Path | None = None,
    gold: str = "em", readings_per_hold: int | None = None, lines_path: Path | None = None,
) -> DiscreteResult:
    """Join every method per protocol step, fit the calibrated model to the gold standard per motor and
    direction, and compute the error table of every method against the gold standard.

    The zero hold (direction 'zero') is the EM's reference and is left out of the error tables. A hold with
    fewer readings than ``readings_per_hold`` (default: half the median hold) is reported in ``notes``;
    recordings that do not overlap the protocol are refused. ``lines_path``: a CSV of 'measure-lines' whose
    ``image`` names the protocol's ``svg`` column (by file name)."""
    protocol = read_protocol(protocol_path)
    _check_dl_sign(Path(protocol_path), protocol)
    tv, av = read_vision(vision_path)
    notes: list[str] = []
    em: EmAngles | None = None
    if em_path is not None:
        rec = read_em_csv(em_path)
        zero = next((p for p in protocol if p["direction"] == "zero"),
                    next((p for p in protocol if p["target_deg"] == 0.0), None))
        if zero is None:
            raise ConfigError("the protocol has no 0 deg step to take the EM zero from")
        mask = (rec.t_s >= zero["t_start_s"]) & (rec.t_s < zero["t_end_s"])
        if not mask.any():
            raise ConfigError("the EM recording has no sample in the protocol's 0 deg step: do the clocks match?")
        em = em_joint_angles(rec, *em_tools, axis=em_axis, zero_mask=mask, sign_reference=(tv, av))
    lines = read_lines_csv(lines_path) if lines_path is not None else None
    steps: list[dict[str, object]] = []
    readings: list[dict[str, object]] = []
    for p in protocol:
        vis = _window(tv, av, p["t_start_s"], p["t_end_s"])
        row: dict[str, object] = {k: p[k] for k in ("step", "target_deg", "motor", "direction", "dl_mm")}
        row.update(vision_n=int(vis.size), vision_mean_deg=float(vis.mean()) if vis.size else math.nan,
                   vision_std_deg=float(vis.std(ddof=1)) if vis.size > 1 else math.nan)
        if em is not None:
            e = _window(em.t_s, em.angle_deg, p["t_start_s"], p["t_end_s"])
            row.update(em_n=int(e.size), em_mean_deg=float(e.mean()) if e.size else math.nan,
                       em_std_deg=float(e.std(ddof=1)) if e.size > 1 else math.nan)
        if tendon is not None:
            if p["direction"] in ("out", "back"):
                servo = p["servo1_deg"] if p["motor"] == 1 else p["servo2_deg"]
                try:
                    row["model_deg"] = tendon.angle_deg(int(p["motor"]), float(servo), str(p["direction"]))
                except ConfigError as exc:
                    raise ConfigError(f"{protocol_path}: line {p['line']} (step {p['step']}): the tendon model "
                                      f"rejects this step: {exc}") from None
            else:
                row["model_deg"] = 0.0
        if svg_dir is not None and p["svg"]:
            svg = _inside(svg_dir, str(p["svg"]))
            row["svg_deg"] = svg_angle_deg(svg) if svg.is_file() else math.nan
        if lines is not None:
            row["lines_deg"] = lines.get(Path(str(p["svg"])).name, math.nan) if p["svg"] else math.nan
        steps.append(row)
        for k, v in enumerate(vis):
            readings.append({"step": p["step"], "target_deg": p["target_deg"], "direction": p["direction"],
                             "reading": k, "vision_deg": float(v)})
    held = sum(1 for st in steps if st["vision_n"])
    if held < max(1, len(steps) / 2):
        raise ConfigError(f"only {held} of the protocol's {len(steps)} holds have vision readings: the protocol and "
                          "the vision CSV do not belong to the same run (or not to the same clock)")
    counts = np.array([int(st["vision_n"]) for st in steps])
    want = readings_per_hold if readings_per_hold is not None else max(2, int(np.median(counts[counts > 0]) // 2))
    if held < len(steps):
        empty = [str(st["step"]) for st in steps if not st["vision_n"]]
        notes.append(f"{len(empty)} of {len(steps)} holds have no vision reading (steps {_steps_list(empty)}); "
                     "they are left out")
    short = [f"{st['step']} ({st['vision_n']})" for st in steps if 0 < int(st["vision_n"]) < want]
    if short:
        notes.append(f"{len(short)} hold(s) have fewer than {want} vision readings: steps {_steps_list(short)}")
    if em is not None:
        em_held = sum(1 for st in steps if st["em_n"])
        if em_held < max(1, len(steps) / 2):
            raise ConfigError(f"only {em_held} of the protocol's {len(steps)} holds have EM samples: the protocol and "
                              "the EM recording do not belong to the same run (or not to the same clock)")
        if em_held < len(steps):
            empty = [str(st["step"]) for st in steps if not st["em_n"]]
            notes.append(f"{len(empty)} of {len(steps)} holds have no EM sample (steps {_steps_list(empty)})")
    gold_col = {"em": "em_mean_deg", "vision": "vision_mean_deg", "svg": "svg_deg", "model": "model_deg",
                "lines": "lines_deg"}.get(gold)
    if gold_col is None or gold_col not in steps[0]:
        raise ConfigError(f"gold standard {gold!r} is not available (give its data, or choose another)")
    gold_v = np.array([s[gold_col] for s in steps], float)
    # the calibrated model: the gold standard against the tendon change, per motor and direction; and, as the
    # reference work does, fitted to the EM sensor and to vision
    fits = fit_regimes(steps, gold_v)
    by_ref: dict[str, dict[tuple[int, str], LinearFit]] = {}
    for name, col in (("em", "em_mean_deg"), ("vision", "vision_mean_deg")):
        if col in steps[0]:
            by_ref[name] = fit_regimes(steps, np.array([s[col] for s in steps], float))
    # scored honestly: each hold predicted by the line fitted to the other holds of its regime
    held_out = leave_one_hold_out(steps, gold_v)
    for s, g, h in zip(steps, gold_v, held_out, strict=True):
        key = (int(s["motor"]), str(s["direction"]))
        s["calibrated_deg"] = float(fits[key].predict(float(s["dl_mm"]))) if key in fits else math.nan
        s["calibrated_held_out_deg"] = float(h)
        s["gold_deg"] = float(g)
    # the zero hold is the EM's reference (its error is 0 by construction): out of the error tables
    scored = np.array([s["direction"] != "zero" for s in steps])
    errors = []
    per_reading_gold = {int(s["step"]): s["gold_deg"] for s in steps}
    kept = [r for r in readings if r["direction"] != "zero"]

    def col(name: str) -> np.ndarray:
        return np.array([s.get(name, math.nan) for s in steps], float)[scored]

    g_s = gold_v[scored]
    methods = {
        "vision (per reading)": (np.array([r["vision_deg"] for r in kept]),
                                 np.array([per_reading_gold[int(r["step"])] for r in kept])),
        "vision (mean per angle)": (col("vision_mean_deg"), g_s),
    }
    if em is not None and gold != "em":
        methods["EM sensor"] = (col("em_mean_deg"), g_s)
    if tendon is not None and gold != "model":
        methods["tendon kinematic model"] = (col("model_deg"), g_s)
    if fits:
        methods[CALIBRATED_FIT] = (col("calibrated_deg"), g_s)
        methods[CALIBRATED_HELD_OUT] = (col("calibrated_held_out_deg"), g_s)
    if "svg_deg" in steps[0] and gold != "svg":
        methods["vector graphics"] = (col("svg_deg"), g_s)
    if "lines_deg" in steps[0] and gold != "lines":
        methods["drawn lines"] = (col("lines_deg"), g_s)
    if gold == "vision":
        methods.pop("vision (mean per angle)")
    scored_on = {CALIBRATED_FIT: "the holds it was fitted to (a fit, not a validation)",
                 CALIBRATED_HELD_OUT: "each hold, by the line fitted to the other holds of its regime"}
    for name, (m, g) in methods.items():
        if np.isfinite(m - g).any():
            errors.append({"method": name, "gold": gold, **error_stats(m, g),
                           "scored_on": scored_on.get(name, "every hold")})
    per_hold = precision_by_hold(np.array([r["step"] for r in readings]), np.array([r["vision_deg"] for r in readings]))
    by_step = {int(s["step"]): s for s in steps}
    precision = [{"step": r["hold"], "target_deg": by_step[int(r["hold"])]["target_deg"],
                  "direction": by_step[int(r["hold"])]["direction"], "n": r["n"], "mean_deg": r["mean_deg"],
                  "std_deg": r["std_deg"]} for r in per_hold]
    return DiscreteResult(steps, readings, errors, precision, fits, gold, notes, hysteresis_table(steps), by_ref)


def calibrated_model(result: DiscreteResult) -> CalibratedModel:
    if not result.fits:
        raise ConfigError("no calibrated fit: the protocol needs steps of each motor and direction with a gold value")
    return CalibratedModel(dict(result.fits))


@dataclass
class ContinuousResult:
    """``lag_s``: how much later the EM shows the motion than vision; ``sign``: the EM axis sign chosen at that
    lag; ``stats_rest``/``stats_motion``: the errors after alignment where the joint is still (the EM angle
    changes by less than ``rest_deg_s``) and where it moves (None when there are no such frames)."""

    lag_s: float
    correlation: float
    stats_raw: dict[str, float]
    stats_aligned: dict[str, float]
    t_s: np.ndarray
    vision_deg: np.ndarray
    em_t_s: np.ndarray
    em_deg: np.ndarray
    sign: float = 1.0
    stats_rest: dict[str, float] | None = None
    stats_motion: dict[str, float] | None = None
    second_correlation: float = math.nan
    second_lag_s: float = math.nan
    notes: list[str] = field(default_factory=list)
    written: list[Path] = field(default_factory=list)  # the report's files, once written


#: below this correlation at the best lag the analysis refuses (vision and EM of one motion correlate by 0.9999 on
#: the simulator, by 0.999 with 1 deg RMS between them on a 40 deg motion; a periodic motion misaligned by half a
#: period where one signal rests correlates by 0.93); below WARN_CORRELATION it warns
MIN_CORRELATION = 0.98
WARN_CORRELATION = 0.995
#: the lag is ambiguous when another lag leaves less than this many times the best lag's misfit (1 - c)
AMBIGUITY_RATIO = 3.0
#: the joint counts as still where the EM angle changes by less than this, deg/s
REST_DEG_S = 5.0
#: at the best lag, vision and EM may disagree by more than OUTLIER_SCALE spreads (and OUTLIER_MIN_DEG) on
#: at most OUTLIER_FRACTION of the frames (glitches); more is a misalignment (e.g. a periodic motion whose true
#: lag lies outside the searched range) and is refused
OUTLIER_SCALE = 10.0
OUTLIER_MIN_DEG = 3.0
OUTLIER_FRACTION = 0.05


def check_lag(lag: LagResult, notes: list[str]) -> None:
    """Refuse a lag that cannot be trusted (at the search range's edge, a poor correlation, another lag that
    explains the signals almost as well); warn (``notes``) of a mediocre correlation."""
    if lag.at_edge:
        raise MeasurementError(
            f"the best lag ({lag.lag_s:+.3f} s) lies at the edge of the searched range (+-{lag.max_lag_s:g} s): the "
            "clocks may differ by more; give a larger --max-lag-s")
    if lag.correlation < MIN_CORRELATION:
        raise MeasurementError(
            f"vision and EM correlate by {lag.correlation:.3f} only at the best lag ({lag.lag_s:+.3f} s): not the same "
            "motion (wrong tools or axis, or recordings of different runs)")
    if math.isfinite(lag.second_correlation) and 1 - lag.second_correlation < AMBIGUITY_RATIO * (1 - lag.correlation):
        raise MeasurementError(
            f"the lag is ambiguous: {lag.lag_s:+.3f} s (correlation {lag.correlation:.4f}) and {lag.second_lag_s:+.3f} "
            f"s ({lag.second_correlation:.4f}) explain the signals almost as well (a periodic motion?); record a "
            "motion that does not repeat, or narrow --max-lag-s")
    if lag.correlation < WARN_CORRELATION:
        notes.append(f"vision and EM correlate by {lag.correlation:.3f} only at the best lag: check the tools and axis")


def analyze_continuous(vision_path: Path, em_path: Path, em_tools: tuple[str, str] = ("1", "2"),
                       em_axis: np.ndarray | None = None, zero_s: float = 0.5, max_lag_s: float = 3.0,
                       rest_deg_s: float = REST_DEG_S, zero_window_s: tuple[float, float] | None = None,
                       ) -> ContinuousResult:
    """Vision and EM on one time base: the lag of EM behind vision (an estimated EM axis gets its sign at the
    best lag), and the errors before and after it, at rest and in motion. The EM zero: the samples of
    ``zero_window_s`` (a rest hold at 0 deg on the EM clock), else the first ``zero_s`` seconds."""
    tv, av = read_vision(vision_path)
    rec = read_em_csv(em_path)
    t0 = np.nanmin(rec.t_s)
    if zero_window_s is not None:
        mask = (rec.t_s >= zero_window_s[0]) & (rec.t_s < zero_window_s[1])
        if not mask.any():
            raise ConfigError("the EM recording has no sample in the rest hold at 0 deg: do the clocks match?")
    else:
        mask = rec.t_s < t0 + zero_s
    em = em_joint_angles(rec, *em_tools, axis=em_axis, zero_mask=mask)
    lag = estimate_lag(tv, av, em.t_s, em.angle_deg, max_lag_s=max_lag_s, signed=True)
    notes: list[str] = []
    if lag.sign < 0 and em_axis is not None:
        raise MeasurementError("the EM angle runs against vision at the best lag: --em-axis points the other way "
                               "(give its negative, or 'auto')")
    check_lag(lag, notes)
    em_deg = lag.sign * em.angle_deg
    _, _, raw = compare_in_time(tv, av, em.t_s, em_deg, 0.0)
    ref, err, aligned = compare_in_time(tv, av, em.t_s, em_deg, lag.lag_s)
    e = err[np.isfinite(err)]
    # the residual's spread from its best quarter (a Gaussian's |x| has its 25th percentile at 0.3186 sigma): a
    # misalignment makes most of the residual large, and the usual robust spread with it
    spread = float(np.percentile(np.abs(e - np.median(e)), 25)) / 0.3186
    limit = max(OUTLIER_SCALE * spread, OUTLIER_MIN_DEG)
    far = float(np.mean(np.abs(e - np.median(e)) > limit))
    if far > OUTLIER_FRACTION:
        raise MeasurementError(
            f"at the best lag ({lag.lag_s:+.3f} s) vision and EM still disagree by more than {limit:.1f} deg on "
            f"{far:.0%} of the frames: the alignment does not explain the recordings (a periodic motion whose "
            "lag lies outside the searched range? give a larger --max-lag-s)")
    ok = np.isfinite(em_deg)
    rate = np.full(tv.shape, np.nan)
    if ok.sum() > 2:
        d = np.gradient(em_deg[ok], em.t_s[ok])
        rate = resample(em.t_s[ok] - lag.lag_s, d, tv)
    still, moving = np.abs(rate) < rest_deg_s, np.abs(rate) >= rest_deg_s
    stats_rest = error_stats(err[still], np.zeros(int(still.sum()))) if np.isfinite(err[still]).any() else None
    stats_motion = error_stats(err[moving], np.zeros(int(moving.sum()))) if np.isfinite(err[moving]).any() else None
    return ContinuousResult(lag.lag_s, lag.correlation, raw, aligned, tv, av, em.t_s, em_deg, lag.sign, stats_rest,
                            stats_motion, lag.second_correlation, lag.second_lag_s, notes)


# -- plots ------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _side(motor: object, direction: object) -> float:
    """+1 where the regime bends the joint to positive angles (motor 2 out, motor 1 back), -1 otherwise."""
    return 1.0 if (motor, direction) in ((2, "out"), (1, "back")) else -1.0


_REGIME_NAMES = {(1, "out"): "motor 1 out", (1, "back"): "motor 1 back", (2, "out"): "motor 2 out",
                 (2, "back"): "motor 2 back"}


def plot_fits(result: DiscreteResult, reference: str) -> bytes | None:
    """The calibrated model fitted to one reference (the reference work's Figs. 6.6 and 6.7): per motor and
    direction, the holds, the line and its 95 % confidence and prediction bands; below, the residuals about
    the line with the same bands (at the scale of the residuals, where the bands are visible)."""

    fits = result.fits_by_reference.get(reference, {})
    if not fits:
        return None
    plt = _plt()
    col = {"em": "em_mean_deg", "vision": "vision_mean_deg"}[reference]
    keys = sorted(fits)
    fig, axes = plt.subplots(2, len(keys), figsize=(3.2 * len(keys) + 1.0, 6.0), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2]})
    for n, key in enumerate(keys):
        fit = fits[key]
        pts = [(float(s["dl_mm"]), float(s[col])) for s in result.steps
               if (s["motor"], s["direction"]) == key and math.isfinite(float(s[col]))]
        x, y = np.array(pts).T
        xs = np.linspace(x.min(), x.max(), 80)
        clo, chi = fit.confidence_band(xs)
        plo, phi = fit.prediction_band(xs)
        top, bottom = axes[0, n], axes[1, n]
        for ax, base in ((top, fit.predict(xs)), (bottom, np.zeros_like(xs))):
            off = fit.predict(xs) - base
            ax.fill_between(xs, plo - off, phi - off, color="C1", alpha=0.18, lw=0, label="95% prediction band")
            ax.fill_between(xs, clo - off, chi - off, color="C0", alpha=0.35, lw=0, label="95% confidence band")
            ax.plot(xs, fit.predict(xs) - off, "-", color="C0", lw=1.2, label="fit")
        top.plot(x, y, "o", ms=4, color="k", mfc="none", label="holds")
        bottom.plot(x, y - fit.predict(x), "o", ms=4, color="k", mfc="none")
        top.set_title(f"{_REGIME_NAMES[key]}\n{fit.slope:.2f} deg/mm, R^2 {fit.r2:.4f}", fontsize=9)
        bottom.set_xlabel("dL of the pulling motor, r (servo - taut) (mm)", fontsize=8)
        if n == 0:
            top.set_ylabel(f"{reference} angle (deg)")
            bottom.set_ylabel("residual (deg)")
            top.legend(fontsize=7, loc="best")
    fig.suptitle(f"Calibrated model fitted to {'the EM sensor' if reference == 'em' else 'vision'}", fontsize=11)
    return figure_png(fig)


def plot_discrete(result: DiscreteResult) -> list[bytes]:

    plt = _plt()
    s = result.steps
    x = np.array([_side(st["motor"], st["direction"]) * abs(float(st["dl_mm"])) for st in s])
    figs = []
    fig, ax = plt.subplots(figsize=(9, 5))
    for col, label, style in (("vision_mean_deg", "vision", "o"), ("em_mean_deg", "EM sensor", "s"),
                              ("model_deg", "tendon kinematic model", "^"), ("svg_deg", "vector graphics", "x"),
                              ("lines_deg", "drawn lines", "d"), ("calibrated_deg", "calibrated model (fit)", "+")):
        if col in s[0]:
            ax.plot(x, [st[col] for st in s], style, ms=5, label=label, mfc="none")
    ax.set_xlabel("|dL| of the pulling motor (mm), signed by the side of the bend")
    ax.set_ylabel("joint angle (deg)")
    ax.legend(fontsize=8)
    ax.set_title("measured angle against tendon change")
    figs.append(figure_png(fig))
    for ref in ("em", "vision"):
        png = plot_fits(result, ref)
        if png is not None:
            figs.append(png)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    scored = [st for st in s if st["direction"] != "zero"]
    tgt = np.array([st["target_deg"] for st in scored], float)
    gold = np.array([st["gold_deg"] for st in scored], float)
    for col, label in (("vision_mean_deg", "vision"), ("model_deg", "tendon model"), ("calibrated_deg", "calibrated"),
                       ("svg_deg", "vector graphics"), ("lines_deg", "drawn lines"), ("em_mean_deg", "EM sensor")):
        if col in s[0] and not (col == "em_mean_deg" and result.gold == "em"):
            a1.plot(tgt, np.array([st[col] for st in scored], float) - gold, "o", ms=4, label=label, mfc="none")
    a1.axhline(0, color="0.5", lw=0.8)
    a1.set_xlabel("target angle (deg)")
    a1.set_ylabel(f"error against {result.gold} (deg)")
    a1.legend(fontsize=8)
    p = result.precision
    for direction, color in (("out", "C0"), ("back", "C1"), ("zero", "0.5")):
        sel = [r for r in p if r["direction"] == direction]
        if sel:
            a2.plot([r["target_deg"] for r in sel], [r["std_deg"] for r in sel], "o", color=color, label=direction)
    a2.set_xlabel("target angle (deg)")
    a2.set_ylabel("vision: std of the readings in a hold (deg)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    figs.append(figure_png(fig))
    return figs


def plot_continuous(result: ContinuousResult) -> bytes:

    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    # the reference (EM) is drawn over the vision dots, so that neither hides the other
    a1.plot(result.t_s, result.vision_deg, "o", ms=3, color="C0", alpha=0.6, zorder=2, label="vision (per frame)")
    a1.plot(result.em_t_s - result.lag_s, result.em_deg, "-", color="k", lw=1.0, zorder=3,
            label=f"EM sensor (reference), shifted by the lag {-result.lag_s * 1000:+.1f} ms")
    a1.set_ylabel("joint angle (deg)")
    a1.set_title("vision against the EM sensor")
    a1.legend(fontsize=8)
    ref = resample(result.em_t_s - result.lag_s, result.em_deg, result.t_s)
    a2.plot(result.t_s, result.vision_deg - ref, ".", ms=4, color="C1", label="vision - EM, after the lag")
    a2.axhline(0, color="0.3", lw=0.8)
    a2.set_ylabel("vision - EM (deg)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    return figure_png(fig)
