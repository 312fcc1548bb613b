"""'calibrate sim': a ChArUco sequence rendered through the simulated camera, calibrated, checked against it."""

import pytest
from typer.testing import CliRunner

from jointvision.app.calibrate import board_spec_from_options
from jointvision.camera.board import BoardSpec
from jointvision.camera.io import load_camera
from jointvision.cli import app
from jointvision.errors import ConfigError
from jointvision.sim.scenes import sim_camera

runner = CliRunner()


class TestCalibrateSim:
    def test_recovers_the_simulated_camera(self, tmp_path):
        out = tmp_path / "camera.yaml"
        r = runner.invoke(app, ["calibrate", "sim", "--views", "4", "--distortion", "5", "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert "against the true (simulated) camera" in r.output
        cam, truth = load_camera(out), sim_camera()
        # measured with 4 views of the default board: fx +0.023 %, fy -0.001 %
        assert cam.fx == pytest.approx(truth.fx, rel=5e-4)
        assert cam.fy == pytest.approx(truth.fy, rel=5e-4)
        assert abs(cam.K[0, 2] - truth.K[0, 2]) < 1.0 and abs(cam.K[1, 2] - truth.K[1, 2]) < 1.0
        for name in ("camera_report.txt", "camera_coverage.png"):
            assert (tmp_path / name).stat().st_size > 0
        assert "against the true" in (tmp_path / "camera_report.txt").read_text()

    def test_default_board_only_for_sim(self):
        assert board_spec_from_options(None, None, None, "sim") == BoardSpec()
        with pytest.raises(ConfigError, match="give the board"):
            board_spec_from_options(None, None, None, "calib/*.png")
        with pytest.raises(ConfigError, match="--square-mm is for --chessboard"):
            board_spec_from_options(None, None, 20.0, "sim")
