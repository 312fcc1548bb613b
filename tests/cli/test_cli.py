import csv

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.camera.io import load_camera, write_opencv_yaml, write_ros_yaml
from jointvision.cli import app
from jointvision.errors import SourceError
from jointvision.io.capture import CameraCapture
from jointvision.io.sinks import CSV_COLUMNS
from jointvision.sim.motion import Motion
from jointvision.sim.scenes import sequence, sim_camera

runner = CliRunner()


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A folder of rendered frames (joint locked at 0 deg, then moving), its camera file and truths."""
    root = tmp_path_factory.mktemp("scene")
    cam = sim_camera()
    write_opencv_yaml(cam, root / "camera.yaml")
    write_ros_yaml(cam, root / "camera_ros.yaml")
    (root / "zero").mkdir()
    (root / "move").mkdir()
    for t, f in sequence(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=4), seed=1):
        cv2.imwrite(str(root / "zero" / f"z{int(t * 30):03d}.png"), f.image)
    truths = []
    for i, (_, f) in enumerate(sequence(Motion(kind="sweep", amplitude_deg=30, step_deg=15, frames_per_angle=1),
                                        seed=2)):
        cv2.imwrite(str(root / "move" / f"m{i:03d}.png"), f.image)
        truths.append(f.angle_deg)
    return root, truths


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_zero_then_track(scene, tmp_path):
    root, truths = scene
    r = runner.invoke(app, ["zero", str(root / "zero"), "--camera", str(root / "camera.yaml"), "--axis", "y",
                            "--out", str(tmp_path / "joint.toml")])
    assert r.exit_code == 0, r.output
    assert "zero offset" in r.output
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", str(root / "camera_ros.yaml"), "--joint",
                            str(tmp_path / "joint.toml"), "--out", str(tmp_path / "angles.csv")])
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "angles.csv")
    assert list(rows[0].keys())[: len(CSV_COLUMNS)] == CSV_COLUMNS
    assert [int(x["frame"]) for x in rows] == list(range(len(truths)))
    assert rows[0]["file"].endswith("m000.png")
    for row, truth in zip(rows, truths, strict=True):
        assert row["status"] == "ok"
        # the zero measured on the sim's glued-off distal marker is removed
        assert float(row["angle_deg"]) == pytest.approx(truth, abs=0.15)  # measured: 0.070 deg at most
        assert float(row["reproj_error_px"]) < 0.04  # measured: 0.020 px at most
        # the markers' blur as the edge model estimates it (the sim renders 0.6 px), and their edges' quality
        assert 0.3 < float(row["blur_px"]) < 0.9
        assert row["edge_quality"] == "ok"


def test_zero_hinge_track(scene, tmp_path):
    root, truths = scene
    joint = tmp_path / "joint.toml"
    cam = str(root / "camera.yaml")
    assert runner.invoke(app, ["zero", str(root / "zero"), "--camera", cam, "--out", str(joint)]).exit_code == 0
    r = runner.invoke(app, ["hinge", str(root / "move"), "--camera", cam, "--joint", str(joint)])
    assert r.exit_code == 0, r.output
    assert "hinge point" in r.output and "[hinge]" in joint.read_text()
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", cam, "--joint", str(joint), "--out",
                            str(tmp_path / "a.csv")])
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "a.csv")
    assert len(rows) == len(truths)
    for row, truth in zip(rows, truths, strict=True):
        assert float(row["angle_deg"]) == pytest.approx(truth, abs=0.15)  # measured: 0.066 deg at most
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", cam, "--joint", str(joint), "--axis", "z",
                            "--frames", "1"])
    assert r.exit_code == 0 and "hinge is not used" in r.output


def test_hinge_needs_motion(scene, tmp_path):
    root, _ = scene
    joint = tmp_path / "joint.toml"
    cam = str(root / "camera.yaml")
    runner.invoke(app, ["zero", str(root / "zero"), "--camera", cam, "--out", str(joint)])
    before = joint.read_text()
    r = runner.invoke(app, ["hinge", str(root / "zero"), "--camera", cam, "--joint", str(joint)])
    assert r.exit_code == 2 and "moved over only" in r.output
    assert joint.read_text() == before  # nothing half-written


def test_first_frames(scene, tmp_path):
    root, _ = scene
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", str(root / "camera.yaml"), "--frames", "2",
                            "--out", str(tmp_path / "a.csv")])
    assert r.exit_code == 0, r.output
    assert len(_read(tmp_path / "a.csv")) == 2
    assert runner.invoke(app, ["track", str(root / "move"), "--camera", str(root / "camera.yaml"), "--frames",
                               "0"]).exit_code == 2


def test_track_glob_and_live_lines(scene):
    root, truths = scene
    r = runner.invoke(app, ["track", str(root / "move" / "m00[0-2].png"), "--camera", str(root / "camera.yaml")])
    assert r.exit_code == 0, r.output
    assert r.output.count(" fps") == 3


def test_overrides_and_wrong_dictionary(scene, tmp_path):
    root, _ = scene
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", str(root / "camera.yaml"), "--dictionary",
                            "DICT_ARUCO_ORIGINAL", "--proximal-id", "860", "--distal-id", "759", "--marker-mm",
                            "14.5", "--axis", "z", "--out", str(tmp_path / "a.csv")])
    # no frame showed a marker: said, and exit 2; the CSV still records every frame
    assert r.exit_code == 2, r.output
    assert "no marker 860 or 759 of DICT_ARUCO_ORIGINAL was found in any of the 5 frames" in r.output
    rows = _read(tmp_path / "a.csv")
    assert rows and all(x["status"] == "missing_both" and x["angle_deg"] == "" for x in rows)


def test_corrupt_image_is_flagged_not_fatal(scene, tmp_path):
    root, _ = scene
    folder = tmp_path / "imgs"
    folder.mkdir()
    for p in sorted((root / "move").iterdir())[:2]:
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "m001b.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    r = runner.invoke(app, ["track", str(folder), "--camera", str(root / "camera.yaml"), "--out",
                            str(tmp_path / "a.csv")])
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "a.csv")
    assert [x["status"] for x in rows] == ["ok", "ok", "bad_frame"]
    assert "corrupt" in rows[2]["error"] and rows[2]["file"].endswith("m001b.png")


def test_image_of_wrong_size_is_flagged(scene, tmp_path):
    root, _ = scene
    folder = tmp_path / "imgs"
    folder.mkdir()
    first = sorted((root / "move").iterdir())[0]
    (folder / "a.png").write_bytes(first.read_bytes())
    cv2.imwrite(str(folder / "b.png"), np.full((300, 300), 128, np.uint8))
    r = runner.invoke(app, ["track", str(folder), "--camera", str(root / "camera.yaml"), "--out",
                            str(tmp_path / "a.csv")])
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "a.csv")
    assert [x["status"] for x in rows] == ["ok", "bad_frame"]
    assert "aspect ratio" in rows[1]["error"]
    assert "1 of 2 frames could not be processed" in r.output


@pytest.mark.parametrize(
    "args,message",
    [
        (["--camera", "{root}/missing.yaml"], "does not exist"),
        (["--camera", "{root}/bad.yaml"], "camera"),
        (["--camera", "{root}/camera.yaml", "--dictionary", "DICT_9X9_1"], "unknown dictionary"),
        (["--camera", "{root}/camera.yaml", "--proximal-id", "77"], "not in DICT_4X4_50"),
        (["--camera", "{root}/camera.yaml", "--axis", "0,0,0"], "not a direction"),
        (["--camera", "{root}/camera.yaml", "--axis", "sideways"], "axis"),
        (["--camera", "{root}/camera.yaml", "--joint", "{root}/bad.yaml"], "TOML"),
        ([], "--camera is required"),
    ],
)
def test_bad_input_one_line_exit_2(scene, args, message):
    root, _ = scene
    (root / "bad.yaml").write_text("%YAML:1.0\ncamera_matrix: [1, 2\n")
    args = [a.format(root=root) for a in args]
    r = runner.invoke(app, ["track", str(root / "move"), *args])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


@pytest.mark.parametrize("source,message", [("nowhere/*.png", "no images match"), ("99", "does not open"),
                                            ("{root}/video.avi", "cannot decode")])
def test_bad_sources(scene, source, message):
    root, _ = scene
    (root / "video.avi").write_bytes(b"RIFF\x00\x00\x00\x00AVI garbage" * 10)
    r = runner.invoke(app, ["track", source.format(root=root), "--camera", str(root / "camera.yaml")])
    assert r.exit_code == 2, r.output
    assert message in r.output


def test_video_file(scene, tmp_path):
    root, truths = scene
    path = tmp_path / "clip.avi"
    frames = sorted((root / "move").iterdir())
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480), isColor=False)
    if not w.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for p in frames:
        w.write(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
    w.release()
    r = runner.invoke(app, ["track", str(path), "--camera", str(root / "camera.yaml"), "--out",
                            str(tmp_path / "v.csv")])
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "v.csv")
    assert len(rows) == len(frames)
    assert float(rows[1]["t_s"]) == pytest.approx(0.1)
    assert all(x["file"] == "" for x in rows)


class _FakeCapture:
    """Delivers n frames, then fails (a camera unplugged mid-run)."""

    def __init__(self, frames, opened=True):
        self.frames = list(frames)
        self.opened = opened

    def isOpened(self):
        return self.opened

    def read(self):
        return (True, self.frames.pop(0)) if self.frames else (False, None)

    def set(self, *_):
        return True

    def release(self):
        pass


class TestCameraCapture:
    def test_unplugged_mid_run(self):
        img = np.zeros((48, 64), np.uint8)
        clock = iter(np.arange(0, 100, 0.5))
        cap = CameraCapture(0, now=lambda: float(next(clock)), capture_factory=lambda i: _FakeCapture([img] * 3),
                            max_failures=2)
        frames = list(cap)
        assert [f.image is not None for f in frames] == [True, True, True, False]
        assert "stopped delivering" in frames[-1].error
        assert frames[1].t_s > frames[0].t_s

    def test_not_opening(self):
        with pytest.raises(SourceError, match="does not open"):
            CameraCapture(3, capture_factory=lambda i: _FakeCapture([], opened=False))


def test_demo(tmp_path):
    r = runner.invoke(app, ["demo", "--out", str(tmp_path), "--duration-s", "1.0"])  # --out-dir: the old spelling
    assert r.exit_code == 0, r.output
    rows = _read(tmp_path / "angles.csv")
    assert len(rows) == 30
    assert (tmp_path / "angles.png").stat().st_size > 10_000
    assert "error vs true angle" in r.output
    err = [abs(float(x["angle_deg"]) - float(x["true_angle_deg"])) for x in rows if x["angle_deg"]]
    assert len(err) == 30 and max(err) < 0.3  # measured: every frame, max 0.144 deg


def test_camera_files_round_trip(tmp_path, data_dir):
    cam = load_camera(data_dir / "tutorial_camera_charuco.yml")
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(452.51, abs=0.01)
    write_ros_yaml(cam, tmp_path / "ros.yaml")
    back = load_camera(tmp_path / "ros.yaml")
    assert np.allclose(back.K, cam.K) and np.allclose(back.dist, cam.dist)
    # no image size in the file: taken from the first image
    nosize = load_camera(data_dir / "tutorial_camera_params.yml")
    assert nosize.width == 0 and nosize.for_image(640, 480).width == 640


def test_help_paragraphs_are_reflowed():
    """A docstring's later paragraphs are joined into running text (Typer would keep their line breaks)."""
    r = runner.invoke(app, ["hinge", "--help"], env={"COLUMNS": "400"}, terminal_width=400)
    assert r.exit_code == 0
    assert "relative rotations (the file's nominal axis is the starting guess); the angle is then measured" in r.output


class TestSourceOptions:
    @pytest.mark.parametrize("command", [["zero"], ["hinge", "--joint", "j.toml"], ["learn-markers", "--joint",
                                                                                    "j.toml"]])
    def test_setup_commands_take_the_sim_options(self, tmp_path, command, monkeypatch):
        from jointvision.joint.model import JointModel, save_joint

        save_joint(JointModel(), tmp_path / "j.toml")
        monkeypatch.chdir(tmp_path)
        r = runner.invoke(app, [command[0], "sim", *command[1:], "--sim-scene", "nope", "--sim-motion", "sweep",
                                "--sim-duration-s", "2"])
        assert r.exit_code == 2 and "unknown simulated scene 'nope'" in r.output, r.output

    def test_zero_on_the_far_scene(self, tmp_path):
        r = runner.invoke(app, ["zero", "sim", "--sim-scene", "far", "--out", str(tmp_path / "j.toml")])
        assert r.exit_code == 0, r.output
        assert "from 15/15 frames" in r.output

    @pytest.mark.parametrize("command", ["track", "zero", "calibrate"])
    def test_a_missing_video_is_named(self, tmp_path, command):
        r = runner.invoke(app, [command, str(tmp_path / "take1.mp4"), "--out", str(tmp_path / "x.csv")])
        assert r.exit_code == 2 and "take1.mp4: no such file or folder" in r.output, r.output

    @pytest.mark.parametrize("command", ["demo", "bench"])
    def test_out_dir_is_kept_as_an_alias(self, command):
        r = runner.invoke(app, [command, "--help"])
        assert "--out" in r.output and "--out-dir" in r.output
