"""jointvision.files: files written with the mode the umask gives a new file."""

import os
import stat

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.files import atomic_write, current_umask, write_text_atomic

runner = CliRunner()


@pytest.fixture
def umask():
    """Set an explicit umask for the test (``umask(0o022)``), the old one restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(old)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


class TestUmask:
    def test_current_umask_reads_the_mask(self, umask):
        umask(0o027)
        assert current_umask() == 0o027
        umask(0o022)
        assert current_umask() == 0o022

    @pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
    def test_atomic_write_honours_the_umask(self, tmp_path, umask, mask, expected):
        umask(mask)
        write_text_atomic(tmp_path / "a.txt", "x\n")
        atomic_write(tmp_path / "b.png", lambda p: cv2.imwrite(str(p), np.zeros((4, 4), np.uint8)))
        assert mode(tmp_path / "a.txt") == expected
        assert mode(tmp_path / "b.png") == expected

    def test_every_file_of_board_and_track_is_0644_under_022(self, tmp_path, umask):
        umask(0o022)
        r = runner.invoke(app, ["board", "--out", str(tmp_path / "board.pdf"), "--dpi", "72"])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["track", "sim", "--frames", "3", "--out", str(tmp_path / "angles.csv")])
        assert r.exit_code == 0, r.output
        files = sorted(p for p in tmp_path.iterdir() if p.is_file())
        assert {p.name for p in files} >= {"board.pdf", "board.svg", "board.png", "board.toml", "angles.csv"}
        assert {p.name: mode(p) for p in files} == {p.name: 0o644 for p in files}


class TestAllOrNone:
    def test_files_appear_together_or_not_at_all(self, tmp_path):
        from jointvision.errors import ConfigError
        from jointvision.files import all_or_none

        with all_or_none():
            write_text_atomic(tmp_path / "a.txt", "a\n")
            assert not (tmp_path / "a.txt").exists()  # renamed at the end, with the others
            write_text_atomic(tmp_path / "b.txt", "b\n")
        assert (tmp_path / "a.txt").read_text() == "a\n" and (tmp_path / "b.txt").read_text() == "b\n"

        def full(_p):
            raise OSError(28, "No space left on device")

        with pytest.raises(ConfigError, match="No space left on device"), all_or_none():
            write_text_atomic(tmp_path / "c.txt", "c\n")
            atomic_write(tmp_path / "d.png", full)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]  # no c.txt, no temporary file
