"""'analyze': the reports of lab runs (discrete, continuous, control), their tables and plots."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..files import Outputs, all_or_none, atomic_write, check_number, claims_folder
from ..lab.experiment import read_session
from ..lab.protocols import Plan
from ..tendon.fit import save_calibrated
from ..tendon.model import load_tendon_joint
from ..validation.control import StepMetrics, plot_control, read_control_csv, step_metrics, tracking_errors
from ..validation.em import em_joint_angles, read_em_csv
from ..validation.experiments import (
    CALIBRATED_FIT,
    CALIBRATED_HELD_OUT,
    ContinuousResult,
    DiscreteResult,
    analyze_continuous,
    analyze_discrete,
    calibrated_model,
    plot_continuous,
    plot_discrete,
    read_protocol,
)
from ..validation.report import figure_png, write_html_report, write_pdf_report, write_tables_csv


# -------------------------------------------------------------------------------------------- validation
def write_report(out_dir: Path, title: str, sections: list, tables: dict[str, list], pdf: bool,
                 also: Sequence[tuple[Path, Callable[[], None]]] = ()) -> list[Path]:
    """The tables (CSV), the files ``also`` names (each written by its function), the HTML report and with
    ``pdf`` the PDF; the report ends with the list of every file written. Returns them in that order."""
    written = []
    with all_or_none():  # every file of the report, or none of them (a full disk, an error)
        for name, rows in tables.items():
            path = out_dir / f"{name}.csv"
            atomic_write(path, lambda p, rows=rows: write_tables_csv(rows, p))
            written.append(path)
        for path, write in also:
            write()
            written.append(path)
        reports = [out_dir / "report.html"] + ([out_dir / "report.pdf"] if pdf else [])
        files = [{"file": p.name, "what": _FILE_NOTES.get(p.stem, "the table of that name, as in the report")}
                 for p in [*written, *reports]]
        sections = [*sections, (f"Files written in {out_dir}", [files])]
        atomic_write(reports[0], lambda p: write_html_report(p, title, sections))
        if pdf:
            atomic_write(reports[1], lambda p: write_pdf_report(p, title, sections))
    return written + reports


#: what each file of a report is, for the report's list of the files written
_FILE_NOTES = {
    "report": "this report",
    "calibrated": "the calibrated tendon model (TOML), for 'control --calibrated' and 'actuate --calibrated'",
    "calibrated_fits": "the fits of the calibrated model, one row per reference, motor and direction",
    "readings": "every reading of every hold, by method",
    "errors": "the error of each method against the reference",
    "steps": "one row per step (hold)",
    "precision": "the spread of the readings within each hold",
    "hysteresis": "the difference between visits of one target angle",
    "lag": "the lag of the EM sensor behind vision and the EM axis sign",
}

#: what the continuous report's lag table means
LAG_NOTE = ("<p>lag_s: how much later the EM sensor shows the motion than vision, s (> 0: EM later), found by "
            "cross-correlating the two signals; vision and EM are compared after shifting EM by it. correlation: "
            "of the two signals at that lag (1: the same shape). em_sign: +1 or -1, the sign the EM angle is "
            "multiplied by to turn the same way as vision (-1 when the EM sensor's axis was taken the opposite "
            "way round). second_lag_s, second_correlation: the next best lag, far from the first; a second "
            "correlation almost as high means the lag cannot be trusted (a periodic motion).</p>")


def report_outputs(out_dir: Path, names: Iterable[str], inputs: Iterable[Path | None], overwrite: bool) -> None:
    outputs = Outputs(inputs, overwrite)
    for n in names:
        outputs.add(out_dir / n)
    outputs.check()


def fit_rows(fits_by_reference: dict[str, dict]) -> list[dict[str, object]]:
    return [{"reference": ref, "motor": m, "direction": d, "slope_deg_per_mm": f.slope, "intercept_deg": f.intercept,
             "slope_se_deg_per_mm": f.slope_se, "intercept_se_deg": f.intercept_se, "r2": f.r2,
             "residual_se_deg": f.residual_se, "n": f.n}
            for ref, fits in fits_by_reference.items() for (m, d), f in sorted(fits.items())]


@claims_folder("out_dir")
def discrete_report(
    protocol: Path, vision: Path, out_dir: Path, em: Path | None = None, em_tools: tuple[str, str] = ("1", "2"),
    em_axis: np.ndarray | None = None, tendon: Path | None = None, svg_dir: Path | None = None, gold: str = "em",
    pdf: bool = False, overwrite: bool = False, readings_per_hold: int | None = None, lines: Path | None = None,
    inputs: Sequence[Path] = (),
) -> DiscreteResult:
    """'jointvision analyze discrete': every method against the gold standard (the zero hold left out), the
    precision of each hold and the hysteresis between visits of one angle, the calibrated model fitted to the
    gold standard (``calibrated.toml``) and to each reference, the report and its tables."""

    names = ["errors.csv", "steps.csv", "precision.csv", "hysteresis.csv", "readings.csv", "calibrated_fits.csv",
             "report.html", "calibrated.toml"] + (["report.pdf"] if pdf else [])
    report_outputs(out_dir, names, [protocol, vision, em, tendon, lines, *inputs], overwrite)
    model = load_tendon_joint(tendon) if tendon is not None else None
    res = analyze_discrete(protocol, vision, em, em_tools, em_axis, model, svg_dir, gold, readings_per_hold, lines)
    fits = fit_rows({**({} if gold in res.fits_by_reference else {gold: res.fits}), **res.fits_by_reference})
    notes = [f"<p>warning: {n}</p>" for n in res.notes]
    notes.append(f"<p>{CALIBRATED_FIT}: scored on the holds it was fitted to, a fit and not a validation (its "
                 f"mean error is 0 by construction). {CALIBRATED_HELD_OUT}: each hold predicted by the line "
                 "fitted to the other holds of its motor and direction (at least 3), a validation on holds the "
                 "line has not seen. <code>scored_on</code> says which.</p>")
    sections = [
        (f"Errors against the gold standard ({gold}); the zero hold (the EM's reference) left out",
         [*notes, res.errors]),
        ("Per step", [res.steps]),
        ("Precision: the spread of the vision readings within each hold", [res.precision]),
        ("Hysteresis: the difference between visits of one target angle", [res.hysteresis]),
        ("Calibrated model: joint angle = slope * dL + intercept (dL = r (servo - taut) of the pulling motor)",
         [fits]),
        ("Plots", plot_discrete(res)),
    ]
    also = [(out_dir / "calibrated.toml", lambda: save_calibrated(calibrated_model(res), out_dir / "calibrated.toml"))
            ] if res.fits else []
    res.written = write_report(out_dir, "Discretized angle measurements", sections,
                               {"errors": res.errors, "steps": res.steps, "precision": res.precision,
                                "hysteresis": res.hysteresis, "readings": res.readings, "calibrated_fits": fits},
                               pdf, also)
    return res


@claims_folder("out_dir")
def continuous_report(
    vision: Path, em: Path, out_dir: Path, em_tools: tuple[str, str] = ("1", "2"), em_axis: np.ndarray | None = None,
    zero_s: float = 0.5, max_lag_s: float = 3.0, pdf: bool = False, overwrite: bool = False,
    inputs: Sequence[Path] = (), zero_window_s: tuple[float, float] | None = None,
) -> ContinuousResult:
    """'jointvision analyze continuous': vision and EM on one time base, the lag (refused when it cannot be
    trusted), the errors as recorded and after alignment, at rest and in motion, the report."""

    check_number(zero_s, "--zero-s", lo=0.0, lo_open=True, hi=3600.0)
    check_number(max_lag_s, "--max-lag-s", lo=0.0, lo_open=True, hi=600.0)
    names = ["lag.csv", "errors.csv", "report.html"] + (["report.pdf"] if pdf else [])
    report_outputs(out_dir, names, [vision, em, *inputs], overwrite)
    res = analyze_continuous(vision, em, em_tools, em_axis, zero_s, max_lag_s, zero_window_s=zero_window_s)
    summary = [{"lag_s": res.lag_s, "correlation": res.correlation, "em_sign": res.sign,
                "second_lag_s": res.second_lag_s, "second_correlation": res.second_correlation}]
    stats = [{"alignment": "as recorded", **res.stats_raw}, {"alignment": "after the lag", **res.stats_aligned}]
    for name, st in (("after the lag, at rest", res.stats_rest), ("after the lag, in motion", res.stats_motion)):
        if st is not None:
            stats.append({"alignment": name, **st})
    notes = [f"<p>warning: {n}</p>" for n in res.notes]
    res.written = write_report(out_dir, "Continuous tracking against the EM sensor",
                  [("Lag of the EM signal behind vision", [*notes, summary, LAG_NOTE]),
                   ("Errors (vision - EM)", [stats]),
                   ("Overlay", [plot_continuous(res)])], {"lag": summary, "errors": stats}, pdf)
    return res


def _control_em(session: Path, t_vision: np.ndarray, vision_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The EM joint angle of a control session (tools 1 and 2, the hinge axis from the motion, its sign from
    vision), zeroed on the rest at 0 deg the run began with (``protocol.csv``'s zero hold); None without an EM
    recording or that rest."""
    em_path, proto = session / "em.csv", session / "protocol.csv"
    try:
        rows = read_protocol(proto) if proto.is_file() else []
        zero = next((p for p in rows if p["direction"] == "zero"), None)
        if zero is None or not em_path.is_file():
            return None
        rec = read_em_csv(em_path)
    except ConfigError:  # no EM rows (the header only), no protocol rows
        return None
    mask = (rec.t_s >= zero["t_start_s"]) & (rec.t_s < zero["t_end_s"])
    if not mask.any():
        return None
    em = em_joint_angles(rec, "1", "2", axis=None, zero_mask=mask, sign_reference=(t_vision, vision_deg))
    return em.t_s, em.angle_deg


def control_report(session: Path, plan: Plan) -> list[StepMetrics]:
    """The report of a control session: the step-response metrics of each held step against every reference
    the session has, side by side: the true angle (the simulator), the EM sensor (when recorded: zeroed on the
    run's first rest at 0 deg) and the filtered vision angle (the controller's own feedback); the tracking error
    over the run, while moving to a new target and while holding it; ``report/steps.csv`` (a row per step and
    reference, ``against`` says which) and ``report/report.html`` with the plots. Returns the metrics against
    the first reference: the truth, else the EM sensor, else vision."""

    cols = read_control_csv(session / "control.csv")
    t = cols["t_s"]
    t0 = t[0] if len(t) else 0.0
    steps = [(a + t0, b + t0, target) for a, b, target in plan.steps]
    refs: list[tuple[str, np.ndarray, np.ndarray]] = []
    truth = np.isfinite(cols["true_angle_deg"]).any()
    if truth:
        refs.append(("true angle (simulator)", t, cols["true_angle_deg"]))
    em = _control_em(session, t, cols["angle_deg"])
    if em is not None:
        refs.append(("EM sensor", *em))
    refs.append(("vision (filtered)", t, cols["angle_deg"]))
    per_ref: dict[str, list[StepMetrics]] = {}
    tracking = []
    for name, tr, yr in refs:
        per_ref[name] = step_metrics(tr, yr, steps)
        k = np.clip(np.searchsorted(t, tr, side="right") - 1, 0, max(len(t) - 1, 0))
        target = np.where(tr >= t0, cols["target_deg"][k], np.nan) if len(t) else np.full(tr.shape, np.nan)
        tracking.append({"against": name, **tracking_errors(tr, yr, target, steps, per_ref[name])})
    rows = [{"against": name, **m.as_row()} for k in range(len(steps)) for name, ms in per_ref.items()
            for m in ms if m.step == k]
    vision_err = cols["angle_deg"] - cols["true_angle_deg"]
    summary = [{"ticks": len(t), "held_ticks": int(np.char.startswith(cols["status"].astype(str), "hold").sum()),
                "measured_against": refs[0][0],
                "vision_rms_vs_truth_deg": float(np.sqrt(np.nanmean(vision_err ** 2))) if truth else None}]
    fig = plot_control(cols, f"jointvision control: {plan.mode}")
    write_report(session / "report", "Closed-loop control of the joint",
                 [("Run", [summary]),
                  ("Tracking error (angle - target, RMS): over the run, while moving to a new target (until it "
                   "settled), while holding it", [tracking]),
                  ("Step response (settling band 0.5 deg; overshoot past the final value) against each reference",
                   [rows]),
                  ("Plots", [figure_png(fig)])], {"steps": rows}, False)
    return per_ref[refs[0][0]]


def session_discrete_report(session: Path, out_dir: Path | None = None, pdf: bool = False, overwrite: bool = False,
                            **options: Any) -> DiscreteResult:
    """'jointvision analyze discrete SESSION/': the discrete report from a session folder (its protocol,
    vision and EM recordings, the tendon model it used, the readings it asked of each hold)."""

    f = read_session(session)
    if f.kind != "discrete":
        raise ConfigError(f"{session} holds a {f.kind} run: use 'analyze {f.kind}'")
    options.setdefault("tendon", f.tendon)
    options.setdefault("readings_per_hold", f.readings)
    if options.get("em_tools") is None:  # not given: the tools the session recorded with
        options["em_tools"] = f.em_tools
    return discrete_report(f.protocol, f.vision, out_dir or session / "report", f.em, pdf=pdf, overwrite=overwrite,
                           inputs=[f.session], **options)


def session_continuous_report(session: Path, out_dir: Path | None = None, pdf: bool = False,
                              overwrite: bool = False, **options: Any) -> ContinuousResult:
    """'jointvision analyze continuous SESSION/': the continuous report from a session folder (the EM zero from
    its first rest hold)."""

    f = read_session(session)
    if f.em is None:
        raise ConfigError(f"{session} has no EM recording to compare vision with")
    zero = next((p for p in read_protocol(f.protocol) if p["direction"] == "zero"), None) if f.protocol.is_file() \
        else None
    window = (float(zero["t_start_s"]), float(zero["t_end_s"])) if zero is not None else None
    if options.get("em_tools") is None:  # not given: the tools the session recorded with
        options["em_tools"] = f.em_tools
    return continuous_report(f.vision, f.em, out_dir or session / "report", pdf=pdf, overwrite=overwrite,
                             inputs=[f.session, f.protocol], zero_window_s=window, **options)
