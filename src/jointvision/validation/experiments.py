"""The validation experiments of the reference work: discretized angles and continuous motion, every
method joined with the gold standard, tables, plots and the report."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..files import shown
from ..tendon.fit import CalibratedModel, LinearFit, fit_line
from ..tendon.model import TendonJoint
from .drawn import svg_angle_deg
from .em import EmAngles, em_joint_angles, read_em_csv
from .stats import compare_in_time, error_stats, estimate_lag, precision_by_angle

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
    steps: list[dict[str, object]]
    readings: list[dict[str, object]]
    errors: list[dict[str, object]]
    precision: list[dict[str, object]]
    fits: dict[tuple[int, str], LinearFit] = field(default_factory=dict)
    gold: str = "em"
    notes: list[str] = field(default_factory=list)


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


def analyze_discrete(
    protocol_path: Path, vision_path: Path, em_path: Path | None = None, em_tools: tuple[str, str] = ("1", "2"),
    em_axis: np.ndarray | None = None, tendon: TendonJoint | None = None, svg_dir: Path | None = None,
    gold: str = "em",
) -> DiscreteResult:
    """Join every method per protocol step, fit the calibrated model to the gold standard per motor and
    direction, and compute the error table of every method against the gold standard."""
    protocol = read_protocol(protocol_path)
    tv, av = read_vision(vision_path)
    em: EmAngles | None = None
    if em_path is not None:
        rec = read_em_csv(em_path)
        zero = next((p for p in protocol if p["target_deg"] == 0.0), None)
        if zero is None:
            raise ConfigError("the protocol has no 0 deg step to take the EM zero from")
        mask = (rec.t_s >= zero["t_start_s"]) & (rec.t_s < zero["t_end_s"])
        if not mask.any():
            raise ConfigError("the EM recording has no sample in the protocol's 0 deg step: do the clocks match?")
        em = em_joint_angles(rec, *em_tools, axis=em_axis, zero_mask=mask, sign_reference=(tv, av))
    steps: list[dict[str, object]] = []
    readings: list[dict[str, object]] = []
    for p in protocol:
        vis = _window(tv, av, p["t_start_s"], p["t_end_s"])
        row: dict[str, object] = {k: p[k] for k in ("step", "target_deg", "motor", "direction", "dl_mm")}
        row.update(vision_n=int(vis.size), vision_mean_deg=float(vis.mean()) if vis.size else math.nan,
                   vision_std_deg=float(vis.std(ddof=1)) if vis.size > 1 else math.nan)
        if em is not None:
            e = _window(em.t_s, em.angle_deg, p["t_start_s"], p["t_end_s"])
            row.update(em_mean_deg=float(e.mean()) if e.size else math.nan,
                       em_std_deg=float(e.std(ddof=1)) if e.size > 1 else math.nan)
        if tendon is not None:
            if p["direction"] in ("out", "back"):
                servo = p["servo1_deg"] if p["motor"] == 1 else p["servo2_deg"]
                row["model_deg"] = tendon.angle_deg(int(p["motor"]), float(servo), str(p["direction"]))
            else:
                row["model_deg"] = 0.0
        if svg_dir is not None and p["svg"]:
            svg = _inside(svg_dir, str(p["svg"]))
            row["svg_deg"] = svg_angle_deg(svg) if svg.is_file() else math.nan
        steps.append(row)
        for k, v in enumerate(vis):
            readings.append({"step": p["step"], "target_deg": p["target_deg"], "reading": k, "vision_deg": float(v)})
    held = sum(1 for st in steps if st["vision_n"])
    if held < max(1, len(steps) / 2):
        raise ConfigError(f"only {held} of the protocol's {len(steps)} holds have vision readings: the protocol and "
                          "the vision CSV do not belong to the same run (or not to the same clock)")
    notes = []
    if held < len(steps):
        empty = [str(st["step"]) for st in steps if not st["vision_n"]]
        notes.append(f"{len(empty)} of {len(steps)} holds have no vision reading (steps {', '.join(empty[:10])}"
                     f"{' ...' if len(empty) > 10 else ''}); they are left out")
    gold_col = {"em": "em_mean_deg", "vision": "vision_mean_deg", "svg": "svg_deg", "model": "model_deg"}.get(gold)
    if gold_col is None or gold_col not in steps[0]:
        raise ConfigError(f"gold standard {gold!r} is not available (give its data, or choose another)")
    gold_v = np.array([s[gold_col] for s in steps], float)
    # the calibrated model: the gold standard against the tendon change, per motor and direction
    fits: dict[tuple[int, str], LinearFit] = {}
    for key in sorted({(int(s["motor"]), str(s["direction"])) for s in steps if s["direction"] in ("out", "back")}):
        sel = [i for i, s in enumerate(steps) if (s["motor"], s["direction"]) == key and math.isfinite(gold_v[i])]
        # each regime starts at the joint's zero: include the 0 deg point at dl 0
        x = np.array([0.0] + [float(steps[i]["dl_mm"]) for i in sel])
        y = np.array([0.0] + [gold_v[i] for i in sel])
        if len(sel) >= 2:
            fits[key] = fit_line(x, y)
    for s, g in zip(steps, gold_v, strict=True):
        key = (int(s["motor"]), str(s["direction"]))
        s["calibrated_deg"] = float(fits[key].predict(float(s["dl_mm"]))) if key in fits else (
            0.0 if s["direction"] == "zero" else math.nan)
        s["gold_deg"] = float(g)
    errors = []
    per_reading_gold = {int(s["step"]): s["gold_deg"] for s in steps}
    methods = {
        "vision (per reading)": (np.array([r["vision_deg"] for r in readings]),
                                 np.array([per_reading_gold[int(r["step"])] for r in readings])),
        "vision (mean per angle)": (np.array([s["vision_mean_deg"] for s in steps], float), gold_v),
    }
    if em is not None and gold != "em":
        methods["EM sensor"] = (np.array([s["em_mean_deg"] for s in steps], float), gold_v)
    if tendon is not None:
        methods["tendon kinematic model"] = (np.array([s["model_deg"] for s in steps], float), gold_v)
    if fits:
        methods["calibrated model"] = (np.array([s["calibrated_deg"] for s in steps], float), gold_v)
    if steps and "svg_deg" in steps[0] and gold != "svg":
        methods["vector graphics"] = (np.array([s["svg_deg"] for s in steps], float), gold_v)
    for name, (m, g) in methods.items():
        if np.isfinite(m - g).any():
            errors.append({"method": name, "gold": gold, **error_stats(m, g)})
    precision = precision_by_angle(np.array([r["target_deg"] for r in readings], float),
                                   np.array([r["vision_deg"] for r in readings]))
    return DiscreteResult(steps, readings, errors, precision, fits, gold, notes)


def calibrated_model(result: DiscreteResult) -> CalibratedModel:
    if not result.fits:
        raise ConfigError("no calibrated fit: the protocol needs steps of each motor and direction with a gold value")
    return CalibratedModel(dict(result.fits))


@dataclass
class ContinuousResult:
    lag_s: float
    correlation: float
    stats_raw: dict[str, float]
    stats_aligned: dict[str, float]
    t_s: np.ndarray
    vision_deg: np.ndarray
    em_t_s: np.ndarray
    em_deg: np.ndarray


def analyze_continuous(vision_path: Path, em_path: Path, em_tools: tuple[str, str] = ("1", "2"),
                       em_axis: np.ndarray | None = None, zero_s: float = 0.5, max_lag_s: float = 1.0,
                       ) -> ContinuousResult:
    """Vision and EM on one time base: the lag of EM behind vision, and the errors before and after it."""
    tv, av = read_vision(vision_path)
    rec = read_em_csv(em_path)
    t0 = np.nanmin(rec.t_s)
    mask = rec.t_s < t0 + zero_s
    em = em_joint_angles(rec, *em_tools, axis=em_axis, zero_mask=mask, sign_reference=(tv, av))
    lag = estimate_lag(tv, av, em.t_s, em.angle_deg, max_lag_s=max_lag_s)
    _, _, raw = compare_in_time(tv, av, em.t_s, em.angle_deg, 0.0)
    _, _, aligned = compare_in_time(tv, av, em.t_s, em.angle_deg, lag.lag_s)
    return ContinuousResult(lag.lag_s, lag.correlation, raw, aligned, tv, av, em.t_s, em.angle_deg)


# -- plots ------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _side(motor: object, direction: object) -> float:
    """+1 where the regime bends the joint to positive angles (motor 2 out, motor 1 back), -1 otherwise."""
    return 1.0 if (motor, direction) in ((2, "out"), (1, "back")) else -1.0


def plot_discrete(result: DiscreteResult) -> list[bytes]:
    from .report import figure_png

    plt = _plt()
    s = result.steps
    x = np.array([_side(st["motor"], st["direction"]) * abs(float(st["dl_mm"])) for st in s])
    figs = []
    fig, ax = plt.subplots(figsize=(9, 5))
    for col, label, style in (("vision_mean_deg", "vision", "o"), ("em_mean_deg", "EM sensor", "s"),
                              ("model_deg", "tendon kinematic model", "^"), ("svg_deg", "vector graphics", "x"),
                              ("calibrated_deg", "calibrated model", "+")):
        if col in s[0]:
            ax.plot(x, [st[col] for st in s], style, ms=5, label=label, mfc="none")
    for (motor, direction), fit in sorted(result.fits.items()):
        xs = np.array(sorted({float(st["dl_mm"]) for st in s if (st["motor"], st["direction"]) == (motor, direction)}
                             | {0.0}))
        xs = np.linspace(xs.min(), xs.max(), 50)
        lo, hi = fit.confidence_band(xs)
        ax.fill_between(_side(motor, direction) * np.abs(xs), lo, hi, alpha=0.15, color="C4")
    ax.set_xlabel("tendon change of the pulling motor (mm), signed by the side of the bend")
    ax.set_ylabel("joint angle (deg)")
    ax.legend(fontsize=8)
    ax.set_title("measured angle against tendon change (95% confidence bands of the calibrated fits)")
    figs.append(figure_png(fig))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    tgt = np.array([st["target_deg"] for st in s], float)
    gold = np.array([st["gold_deg"] for st in s], float)
    for col, label in (("vision_mean_deg", "vision"), ("model_deg", "tendon model"), ("calibrated_deg", "calibrated"),
                       ("svg_deg", "vector graphics"), ("em_mean_deg", "EM sensor")):
        if col in s[0]:
            a1.plot(tgt, np.array([st[col] for st in s], float) - gold, "o", ms=4, label=label, mfc="none")
    a1.axhline(0, color="0.5", lw=0.8)
    a1.set_xlabel("target angle (deg)")
    a1.set_ylabel(f"error against {result.gold} (deg)")
    a1.legend(fontsize=8)
    p = result.precision
    a2.bar([r["target_deg"] for r in p], [r["std_deg"] for r in p], width=3)
    a2.set_xlabel("target angle (deg)")
    a2.set_ylabel("vision: standard deviation of the readings (deg)")
    fig.tight_layout()
    figs.append(figure_png(fig))
    return figs


def plot_continuous(result: ContinuousResult) -> bytes:
    from .report import figure_png

    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    a1.plot(result.em_t_s - result.lag_s, result.em_deg, "-", color="0.5", lw=1.5,
            label=f"EM sensor, shifted by {-result.lag_s * 1000:+.1f} ms")
    a1.plot(result.t_s, result.vision_deg, ".", ms=4, label="vision")
    a1.set_ylabel("joint angle (deg)")
    a1.legend(fontsize=8)
    from .stats import resample

    ref = resample(result.em_t_s - result.lag_s, result.em_deg, result.t_s)
    a2.plot(result.t_s, result.vision_deg - ref, ".", ms=4, color="C1")
    a2.axhline(0, color="0.5", lw=0.8)
    a2.set_ylabel("vision - EM (deg)")
    a2.set_xlabel("time (s)")
    fig.tight_layout()
    return figure_png(fig)
