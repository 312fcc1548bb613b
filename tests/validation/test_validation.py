"""End to end on the simulator: a discretized and a continuous experiment analysed by one command each."""

import csv

import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.sim.experiment import simulate_continuous, simulate_discrete
from jointvision.tendon.fit import load_calibrated

runner = CliRunner()


@pytest.fixture(scope="module")
def discrete(tmp_path_factory):
    root = tmp_path_factory.mktemp("discrete")
    simulate_discrete(root, seed=3, step_deg=10.0, readings=3, hold_s=0.5,
                      on_progress=lambda done, total: PROGRESS.append((done, total)))
    return root


#: what simulate_discrete told of its progress while the fixture ran
PROGRESS: list[tuple[int, int]] = []


def test_simulate_tells_its_progress(discrete):
    with open(discrete / "vision.csv", newline="") as fh:
        frames = len(list(csv.DictReader(fh)))
    assert PROGRESS == [(k, frames) for k in range(1, frames + 1)]


def _errors(path):
    with open(path, newline="") as fh:
        return {r["method"]: r for r in csv.DictReader(fh)}


def test_discrete_experiment(discrete, tmp_path):
    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(discrete / "protocol.csv"), "--vision",
                            str(discrete / "vision.csv"), "--em", str(discrete / "em.csv"), "--tendon",
                            str(discrete / "tendon.toml"), "--svg-dir", str(discrete), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    err = _errors(tmp_path / "errors.csv")
    rms = {k: float(v["rms_error_deg"]) for k, v in err.items()}
    # the derived model shows the as-built joint's bias; the calibrated model removes most of it
    assert rms["tendon kinematic model"] > 2.0
    assert rms["calibrated model (fit)"] < 0.25 * rms["tendon kinematic model"]
    # scored on holds its line has not seen it does worse than on its own holds, still far better than the
    # derived model
    assert rms["calibrated model (fit)"] < rms["calibrated model (leave-one-hold-out)"] < 0.5 * rms[
        "tendon kinematic model"]
    assert err["calibrated model (fit)"]["scored_on"].startswith("the holds it was fitted to")
    assert abs(float(err["calibrated model (fit)"]["mean_error_deg"])) < 1e-9  # a least-squares fit: 0 by construction
    # vision agrees with the EM sensor at the EM sensor's own accuracy level
    assert rms["vision (per reading)"] < 0.3
    assert 0.2 < rms["vector graphics"] < 2.0
    # against the truth: the EM angle per step is the true angle within its noise
    with open(discrete / "truth.csv", newline="") as fh:
        truth = {int(x["step"]): float(x["true_deg"]) for x in csv.DictReader(fh)}
    with open(tmp_path / "steps.csv", newline="") as fh:
        steps = list(csv.DictReader(fh))
    em_err = [float(s["em_mean_deg"]) - truth[int(s["step"])] for s in steps]
    assert np.sqrt(np.mean(np.square(em_err))) < 0.15
    model = load_calibrated(tmp_path / "calibrated.toml")
    assert set(model.fits) == {(1, "out"), (1, "back"), (2, "out"), (2, "back")}
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "calibrated model" in html  # + the fits to EM and vision
    # the calibrated actuation map pulls more tendon than the derived one to reach the same angle (the joint as
    # built bends less than designed)
    r = runner.invoke(app, ["actuate", "20", "--tendon", str(discrete / "tendon.toml"), "--calibrated",
                            str(tmp_path / "calibrated.toml"), "--out", str(tmp_path / "cal.csv")])
    assert r.exit_code == 0, r.output
    runner.invoke(app, ["actuate", "20", "--tendon", str(discrete / "tendon.toml"), "--out", str(tmp_path / "d.csv")])
    with open(tmp_path / "cal.csv", newline="") as fh, open(tmp_path / "d.csv", newline="") as fd:
        cal, der = next(csv.DictReader(fh)), next(csv.DictReader(fd))
    assert float(cal["servo2_deg"]) > float(der["servo2_deg"]) + 1.0


def test_continuous_lag(tmp_path):
    simulate_continuous(tmp_path / "exp", seed=1, duration_s=5.0, em_delay_s=0.085)
    r = runner.invoke(app, ["analyze", "continuous", "--vision", str(tmp_path / "exp" / "vision.csv"), "--em",
                            str(tmp_path / "exp" / "em.csv"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    with open(tmp_path / "rep" / "lag.csv", newline="") as fh:
        lag = float(next(csv.DictReader(fh))["lag_s"])
    assert lag == pytest.approx(0.085, abs=0.004)
    with open(tmp_path / "rep" / "errors.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[1]["rms_error_deg"]) < 0.3 < float(rows[0]["rms_error_deg"])


@pytest.mark.parametrize("change,message", [
    (lambda p: p.write_text("step,target_deg\n1,0\n"), "lacks the column"),
    (lambda p: p.write_text(""), "is empty"),
    (lambda p: p.unlink(), "does not exist"),
])
def test_bad_protocol(discrete, tmp_path, change, message):
    proto = tmp_path / "protocol.csv"
    proto.write_bytes((discrete / "protocol.csv").read_bytes())
    change(proto)
    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(proto), "--vision", str(discrete / "vision.csv"),
                            "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and message in r.output


def test_em_without_overlap(discrete, tmp_path):
    shifted = tmp_path / "em.csv"
    with open(discrete / "em.csv", newline="") as fh, open(shifted, "w", newline="") as out:
        rows = list(csv.reader(fh))
        w = csv.writer(out)
        w.writerow(rows[0])
        for row in rows[1:]:
            w.writerow([f"{float(row[0]) + 1000:.6f}", *row[1:]])
    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(discrete / "protocol.csv"), "--vision",
                            str(discrete / "vision.csv"), "--em", str(shifted), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "do the clocks match" in r.output
    r = runner.invoke(app, ["analyze", "continuous", "--vision", str(discrete / "vision.csv"), "--em", str(shifted),
                            "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "overlap" in r.output


def test_mismatched_protocol(discrete, tmp_path):
    with open(discrete / "protocol.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(tmp_path / "p.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            r["t_start_s"], r["t_end_s"] = str(float(r["t_start_s"]) + 500), str(float(r["t_end_s"]) + 500)
            w.writerow(r)
    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(tmp_path / "p.csv"), "--vision",
                            str(discrete / "vision.csv"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "same run" in r.output


def test_bad_em_tools(discrete, tmp_path):
    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(discrete / "protocol.csv"), "--vision",
                            str(discrete / "vision.csv"), "--em", str(discrete / "em.csv"), "--em-tools", "1,9",
                            "--out", str(tmp_path)])
    assert r.exit_code == 2 and "no tool '9'" in r.output


def test_discrete_report_pdf_reads_like_a_paper(discrete, tmp_path):
    import pdfplumber

    r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(discrete / "protocol.csv"), "--vision",
                            str(discrete / "vision.csv"), "--em", str(discrete / "em.csv"), "--tendon",
                            str(discrete / "tendon.toml"), "--svg-dir", str(discrete), "--out", str(tmp_path),
                            "--pdf"])
    assert r.exit_code == 0, r.output
    # the closing line names every file written, and nothing else is in the folder
    closing = r.output.strip().splitlines()[-1]
    named = closing.removeprefix("-> ").split(", ")
    assert sorted(named) == sorted(str(p) for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert str(tmp_path / "calibrated.toml") in named and str(tmp_path / "report.pdf") in named
    with pdfplumber.open(str(tmp_path / "report.pdf")) as pdf:
        pages = [(p.extract_text() or "", len(p.lines)) for p in pdf.pages]
    # several ruled tables a page (a rule above and below the header and below the last row of each)
    first, rules = pages[0]
    assert "Errors against the gold standard" in first and "Per step" in first
    assert rules >= 6
    assert len(pages) <= 6  # measured: 5 (it was a page for each table and each figure)
    text = "\n".join(t for t, _ in pages)
    assert "Files written in" in text
    for p in named:
        assert p.rsplit("/", 1)[-1] in text
