"""Batch processing: manifests checked before any work, identical results on every backend, resume after a kill,
failures as summary rows. Recordings are tiny simulated videos (320x240, a few frames)."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from jointvision.app import batch as jb
from jointvision.cli import app
from jointvision.errors import ConfigError, SourceError
from jointvision.joint.model import JointModel, save_joint
from jointvision.sim.recordings import render_motion, small_scene, write_camera, write_images, write_video

runner = CliRunner()
FRAMES = 6


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Three simulated videos, a folder of images, the camera and a joint file."""
    root = tmp_path_factory.mktemp("lab")
    write_camera(root / "camera.yaml")
    save_joint(JointModel(), root / "joint.toml")
    for i in range(3):
        write_video(root / f"trial{i}.avi", render_motion(FRAMES, seed=i))
    write_images(root / "stills", render_motion(4, seed=5))
    return root


def _manifest(path: Path, rows: list[dict[str, str]], columns=None) -> Path:
    columns = columns or list(rows[0])
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return path


def _rows(lab, names=("trial0", "trial1", "trial2")):
    return [{"source": f"{n}.avi", "camera": "camera.yaml", "joint": "joint.toml"} for n in names]


def _summary(folder: Path) -> dict[str, dict[str, str]]:
    with (folder / "summary.csv").open(newline="") as fh:
        return {r["name"]: r for r in csv.DictReader(fh)}


# ------------------------------------------------------------------------------------------- manifests
class TestManifest:
    def test_csv_rows_with_options_and_relative_paths(self, lab):
        m = _manifest(lab / "m.csv", [
            {"source": "trial0.avi", "camera": "camera.yaml", "joint": "joint.toml", "name": "", "filter": "kalman",
             "fps": "", "axis": "", "proximal_id": ""},
            {"source": "stills", "camera": "camera.yaml", "joint": "", "name": "s", "filter": "", "fps": "25",
             "axis": "z", "proximal_id": "7"},
        ])
        a, b = jb.read_manifest(m)
        assert (a.name, Path(a.source), a.camera, a.joint) == ("trial0", lab / "trial0.avi", lab / "camera.yaml",
                                                             lab / "joint.toml")
        assert a.options.filter == "kalman" and a.options.fps is None
        assert (b.name, b.joint, b.options.fps, b.options.axis, b.options.proximal_id) == ("s", None, 25.0, "z", 7)

    def test_toml(self, lab):
        (lab / "m.toml").write_text('[[recording]]\nsource = "trial1.avi"\ncamera = "camera.yaml"\n'
                                    'joint = "joint.toml"\nname = "t1"\nframes = 3\nmarker_mm = 9.5\n')
        (r,) = jb.read_manifest(lab / "m.toml")
        assert (r.name, r.options.frames, r.options.marker_mm) == ("t1", 3, 9.5)

    def test_command_line_options_are_defaults(self, lab):
        m = _manifest(lab / "m.csv", [{"source": "trial0.avi", "camera": "", "joint": "", "filter": ""},
                                      {"source": "trial1.avi", "camera": "", "joint": "", "filter": "none"}])
        a, b = jb.read_manifest(m, lab / "camera.yaml", lab / "joint.toml", jb.TrackOptions(filter="kalman"))
        assert a.camera == lab / "camera.yaml" and a.joint == lab / "joint.toml"
        assert (a.options.filter, b.options.filter) == ("kalman", "none")

    @pytest.mark.parametrize("text, message", [
        ("source,camera,joint,axes\ntrial0.avi,camera.yaml,joint.toml,y\n", "unknown column 'axes'"),
        ("source,camera\ntrial0.avi,camera.yaml\n", "column 'joint' is missing"),
        ("source,camera,joint,fps\ntrial0.avi,camera.yaml,joint.toml,fast\n", "row 2: column 'fps' must be a number"),
        ("source,camera,joint,filter\ntrial0.avi,camera.yaml,joint.toml,kalmann\n", "column 'filter' must be one of"),
        ("source,camera,joint,frames\ntrial0.avi,camera.yaml,joint.toml,0\n", "column 'frames' must be >= 1"),
        ("source,camera,joint\ntrial0.avi,camera.yaml,joint.toml,extra\n", "row 2 has 4 cells"),
        ("source,camera,joint\n", "holds no recording"),
    ])
    def test_csv_errors(self, lab, tmp_path, text, message):
        m = lab / "bad.csv"
        m.write_text(text)
        with pytest.raises(ConfigError, match=message):
            jb.read_manifest(m)

    def test_toml_unknown_field(self, lab):
        (lab / "bad.toml").write_text('[[recording]]\nsource = "trial0.avi"\ncamera = "camera.yaml"\nfilterr = 1\n')
        with pytest.raises(ConfigError, match=r"field 'recording\[0\].filterr' is not known"):
            jb.read_manifest(lab / "bad.toml")

    @pytest.mark.parametrize("row, error, message", [
        ({"camera": "nocamera.yaml"}, ConfigError, "row 3: camera file .*nocamera.yaml does not exist"),
        ({"joint": "nojoint.toml"}, ConfigError, "row 3: joint file .*nojoint.toml does not exist"),
        ({"source": "missing.avi"}, SourceError, "row 3: video file .*missing.avi does not exist"),
        ({"axis": "w"}, ConfigError, "row 3: .*axis"),
        ({"dictionary": "DICT_NOPE"}, ConfigError, "row 3: .*DICT_NOPE"),
        ({"proximal_id": "42"}, ConfigError, "row 3: proximal and distal ids must differ"),
        ({"name": "trial0"}, ConfigError, "row 3 and .*row 2 both give results named 'trial0'"),
        ({"name": "summary"}, ConfigError, "row 3: 'summary' cannot name a result file"),
        ({"source": "0"}, ConfigError, "row 3: source '0' is no recording"),
    ])
    def test_rows_checked_before_any_work(self, lab, tmp_path, row, error, message):
        base = {"source": "trial1.avi", "camera": "camera.yaml", "joint": "joint.toml", "name": "", "axis": "",
                "dictionary": "", "proximal_id": ""}
        good = {**base, "source": "trial0.avi"}
        m = _manifest(lab / "rows.csv", [good, {**base, **row}])
        out = tmp_path / "out"
        with pytest.raises(error, match=message):
            jb.batch(m, out)
        assert not (out / "trial0.csv").exists() and not (out / "summary.csv").exists()

    def test_cli_error_is_one_line(self, lab, tmp_path):
        m = _manifest(lab / "cli.csv", [{"source": "trial0.avi", "camera": "camera.yaml", "joint": "joint.toml",
                                         "axes": "y"}])
        r = runner.invoke(app, ["batch", str(m), "--out", str(tmp_path / "out")])
        assert r.exit_code == 2
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "unknown column 'axes'" in lines[0]

    def test_folder_mode(self, lab, tmp_path):
        recs = jb.folder_recordings(lab, lab / "camera.yaml", None, jb.TrackOptions(filter="kalman"))
        assert [r.name for r in recs] == ["stills", "trial0", "trial1", "trial2"]
        assert all(r.options.filter == "kalman" for r in recs)
        with pytest.raises(ConfigError, match="--camera is required"):
            jb.folder_recordings(lab, None, None)
        (tmp_path / "a.avi").write_bytes(b"x")
        (tmp_path / "a.mp4").write_bytes(b"x")
        with pytest.raises(ConfigError, match="both give results named 'a'"):
            jb.check_batch(jb.folder_recordings(tmp_path, lab / "camera.yaml", None), tmp_path / "out")

    def test_results_folder_guarded(self, lab, tmp_path):
        out = tmp_path / "out"
        out.mkdir()
        (out / "trial0.csv").write_text("mine\n")
        m = _manifest(lab / "g.csv", _rows(lab, ["trial0"]))
        with pytest.raises(ConfigError, match="not written by 'jointvision batch'"):
            jb.batch(m, out, jobs=1)
        assert (out / "trial0.csv").read_text() == "mine\n"
        jb.batch(m, out, jobs=1, overwrite=True)
        assert (out / "trial0.csv").read_text().startswith("frame,")
        # a result that would replace an input (here the manifest) is refused, even in a batch's own folder
        inside = _manifest(out / "summary.csv", _rows(lab, ["trial0"]))
        (out / "summary.csv").write_text(m.read_text().replace("trial0.avi", str(lab / "trial0.avi"))
                                         .replace("camera.yaml", str(lab / "camera.yaml"))
                                         .replace("joint.toml", str(lab / "joint.toml")))
        with pytest.raises(ConfigError, match="summary.csv is one of the inputs"):
            jb.batch(inside, out, jobs=1)


# ---------------------------------------------------------------------------------------------- backends
def _track_reference(lab, tmp_path, name, *options):
    """What 'jointvision track' writes for the recording (the reference the batch must equal)."""
    out = tmp_path / f"ref_{name}{'_'.join(options)}.csv"
    r = runner.invoke(app, ["track", str(lab / f"{name}.avi"), "--camera", str(lab / "camera.yaml"), "--joint",
                            str(lab / "joint.toml"), "--out", str(out), *options])
    assert r.exit_code == 0, r.output
    return jb.read_results(out)


@pytest.mark.slow  # 11-16 s here (the same recordings sequentially, on a process pool and on dask)
def test_backends_give_what_track_writes(lab, tmp_path):
    rows = _rows(lab) + [{"source": "trial1.avi", "camera": "camera.yaml", "joint": "joint.toml",
                          "name": "trial1_kalman", "filter": "kalman"}]
    for r in rows[:3]:
        r.update(name="", filter="")
    m = _manifest(lab / "backends.csv", rows)
    results = {}
    for label, kwargs in [("sequential", {"jobs": 1}), ("pool", {"jobs": 2}), ("dask", {"jobs": 2, "dask": "local"})]:
        res = jb.batch(m, tmp_path / label, **kwargs)
        assert [r.state for r in res.results] == ["done"] * 4, [r.error for r in res.results]
        results[label] = res
    assert results["sequential"].backend == "sequential"
    assert results["pool"].backend == "2 processes"
    assert results["dask"].backend == "dask local"
    refs = {n: _track_reference(lab, tmp_path, n) for n in ("trial0", "trial1", "trial2")}
    refs["trial1_kalman"] = _track_reference(lab, tmp_path, "trial1", "--filter", "kalman")
    assert refs["trial1_kalman"] != refs["trial1"] and "angle_raw_deg" in refs["trial1_kalman"][0]
    for label in results:
        for name, ref in refs.items():
            got = jb.read_results(tmp_path / label / f"{name}.csv")
            assert got == ref, (label, name)
    # the summary agrees with the CSVs
    for name, row in _summary(tmp_path / "pool").items():
        ref = refs[name]
        angles = [float(r["angle_deg"]) for r in ref if r["angle_deg"]]
        assert int(row["frames"]) == len(ref) == FRAMES
        assert int(row["frames_measured"]) == len(angles)
        assert float(row["angle_min_deg"]) == pytest.approx(min(angles), rel=1e-5)
        assert float(row["angle_max_deg"]) == pytest.approx(max(angles), rel=1e-5)
        counts = {}
        for r in ref:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        assert row["statuses"] == " ".join(f"{k}:{v}" for k, v in sorted(counts.items()))
        assert row["state"] == "done" and float(row["fps"]) > 0 and row["error"] == ""


def test_rerun_skips_unchanged_and_redoes_changed(lab, tmp_path):
    work = tmp_path / "data"
    shutil.copytree(lab, work, ignore=shutil.ignore_patterns("*.csv", "*.toml", "stills"))
    save_joint(JointModel(), work / "joint.toml")
    m = _manifest(work / "m.csv", [{**r, "filter": ""} for r in _rows(work)])
    out = tmp_path / "out"
    jb.batch(m, out, jobs=1)
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.csv") if p.name != "summary.csv"}
    time.sleep(0.01)
    res = jb.batch(m, out, jobs=1)
    assert [r.state for r in res.results] == ["unchanged"] * 3
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.csv") if p.name != "summary.csv"} == mtimes
    assert _summary(out)["trial1"]["frames"] == str(FRAMES)  # the stored summary row
    # an option of one row, a new recording (its file replaced), the joint file: each recomputes what it touches
    trial0 = jb.read_results(out / "trial0.csv")
    _manifest(m, [{**r, "filter": "kalman" if i == 0 else ""} for i, r in enumerate(_rows(work))])
    shutil.copy(lab / "trial0.avi", work / "trial2.avi")
    res = jb.batch(m, out, jobs=1)
    assert [r.state for r in res.results] == ["done", "unchanged", "done"]
    assert jb.read_results(out / "trial2.csv") == trial0
    assert "angle_raw_deg" in jb.read_results(out / "trial0.csv")[0]
    save_joint(JointModel(marker_mm=9.5), work / "joint.toml")
    assert [r.state for r in jb.batch(m, out, jobs=1).results] == ["done"] * 3
    # a result edited or removed since is tracked again
    with (out / "trial1.csv").open("a") as fh:
        fh.write("edited\n")
    (out / "trial2.csv").unlink()
    assert [r.state for r in jb.batch(m, out, jobs=1).results] == ["unchanged", "done", "done"]


def test_a_failing_recording_does_not_stop_the_others(lab, tmp_path):
    work = tmp_path / "data"
    work.mkdir()
    for n in ("trial0", "trial1"):
        shutil.copy(lab / f"{n}.avi", work / f"{n}.avi")
    (work / "broken.avi").write_bytes(b"not a video" * 100)
    # a camera of another aspect ratio: 'track' stops at the first frame
    write_camera(work / "wide.yaml", small_scene(320, 180))
    rows = [{"source": "trial0.avi", "camera": str(lab / "camera.yaml"), "joint": "", "name": ""},
            {"source": "broken.avi", "camera": str(lab / "camera.yaml"), "joint": "", "name": ""},
            {"source": "trial1.avi", "camera": "wide.yaml", "joint": "", "name": "wide"},
            {"source": "trial1.avi", "camera": str(lab / "camera.yaml"), "joint": "", "name": ""}]
    m = _manifest(work / "m.csv", rows)
    out = tmp_path / "out"
    r = runner.invoke(app, ["batch", str(m), "--out", str(out), "--jobs", "2"])
    assert r.exit_code == 1, r.output
    s = _summary(out)
    assert [s[n]["state"] for n in ("trial0", "broken", "wide", "trial1")] == ["done", "failed", "failed", "done"]
    assert "cannot decode" in s["broken"]["error"] and "aspect" in s["wide"]["error"]
    assert "\n" not in s["broken"]["error"] and s["trial0"]["error"] == ""
    assert "failed: broken:" in r.output
    assert not (out / "broken.csv").exists() and not list(out.glob(".*.part"))
    assert (out / "trial1.csv").exists() and int(s["trial1"]["frames_measured"]) == FRAMES
    # a re-run tries the failed ones again and skips the rest
    res = jb.batch(m, out, jobs=1)
    assert [x.state for x in res.results] == ["unchanged", "failed", "failed", "unchanged"]


def test_dask_extra_named_when_missing(lab, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    m = _manifest(lab / "d.csv", _rows(lab, ["trial0"]))
    with pytest.raises(ConfigError, match=r"jointvision\[cluster\]"):
        jb.batch(m, tmp_path / "out", dask="local")


# ------------------------------------------------------------------------------------------------ resume
@pytest.mark.slow  # 7-16 s each here, by the load of the machine
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_resume_after_a_kill(lab, tmp_path, sig):
    """A batch killed half way, then run again: the results equal an uninterrupted run's, and the recordings
    completed before the kill are not tracked again."""
    work = tmp_path / "data"
    work.mkdir()
    n = 10
    for i in range(n):
        shutil.copy(lab / f"trial{i % 3}.avi", work / f"rec{i}.avi")
    m = _manifest(work / "m.csv", [{"source": f"rec{i}.avi", "camera": str(lab / "camera.yaml"),
                                    "joint": str(lab / "joint.toml")} for i in range(n)])
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "from jointvision.cli import main; main()", "batch", str(m), "--out", str(out),
           "--jobs", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("*.key.json"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        proc.send_signal(sig)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.5)  # the workers die with the batch: nothing is completed after it
    before = {p.name[: -len(jb.KEY_SUFFIX)]: (out / p.name.replace(jb.KEY_SUFFIX, ".csv")).stat().st_mtime_ns
              for p in out.glob("*.key.json")}
    time.sleep(0.5)
    assert len(list(out.glob("*.key.json"))) == len(before)
    assert 2 <= len(before) < n, "the batch was not killed half way"
    res = jb.batch(m, out, jobs=2)
    states = {r.name: r.state for r in res.results}
    assert {k for k, v in states.items() if v == "unchanged"} == set(before)
    assert all(v == "done" for k, v in states.items() if k not in before)
    for name, mtime in before.items():
        assert (out / f"{name}.csv").stat().st_mtime_ns == mtime
    ref_out = tmp_path / "ref"  # uninterrupted, one after the other
    jb.batch(_manifest(lab / "ref.csv", _rows(lab)), ref_out, jobs=1)
    for i in range(n):
        assert jb.read_results(out / f"rec{i}.csv") == jb.read_results(ref_out / f"trial{i % 3}.csv")
    assert not list(out.glob(".*.part"))
    assert len(_summary(out)) == n


def test_one_progress_bar_counts_recordings_and_frames(lab, tmp_path, monkeypatch):
    monkeypatch.setattr(jb, "FRAMES_EVERY_S", 0.0)  # every frame reported
    m = _manifest(lab / "p.csv", _rows(lab, ["trial0", "trial1"]))
    tasks = jb.check_batch(jb.read_manifest(m), tmp_path / "out")
    clock = iter(range(1000))
    seen = []
    jb.run_batch(tasks, tmp_path / "out", jobs=1, progress=lambda *a: seen.append(a), now=lambda: float(next(clock)))
    assert seen[-1][:2] == (2, 2) and seen[-1][2].startswith("2 done, 0 failed, 0 unchanged")
    assert len(seen) >= 2 * FRAMES  # frame by frame while a recording runs
    rates = [float(s[2].split(", ")[-1].split()[0]) for s in seen]
    assert all(r > 0 for r in rates)
    # frames per second overall: the frames so far over the clock's seconds since the start
    assert rates[-1] == pytest.approx(2 * FRAMES / (len(seen)), rel=0.2)
    jb.run_batch(tasks, tmp_path / "out", jobs=1, progress=lambda *a: seen.append(a))
    assert seen[-1][:2] == (2, 2) and seen[-1][2].startswith("0 done, 0 failed, 2 unchanged")


def test_content_hash_ignores_a_touched_file(lab, tmp_path):
    work = tmp_path / "data"
    work.mkdir()
    shutil.copy(lab / "trial0.avi", work / "trial0.avi")
    m = _manifest(work / "m.csv", [{"source": "trial0.avi", "camera": str(lab / "camera.yaml"), "joint": ""}])
    jb.batch(m, tmp_path / "out", jobs=1, content_hash=True)
    st = (work / "trial0.avi").stat()
    os.utime(work / "trial0.avi", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched, same content
    assert jb.batch(m, tmp_path / "out", jobs=1, content_hash=True).results[0].state == "unchanged"
    assert jb.batch(m, tmp_path / "out", jobs=1).results[0].state == "done"  # by size and time: a change
    with (work / "trial0.avi").open("r+b") as fh:  # same size and time, other content
        fh.seek(st.st_size // 2)
        byte = fh.read(1)
        fh.seek(st.st_size // 2)
        fh.write(bytes([byte[0] ^ 1]))
    os.utime(work / "trial0.avi", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert jb.batch(m, tmp_path / "out", jobs=1).results[0].state == "unchanged"
    assert jb.batch(m, tmp_path / "out", jobs=1, content_hash=True).results[0].state != "unchanged"
