"""Stop signals: SIGINT, SIGTERM and SIGHUP end a run as Ctrl-C does, between steps inside a checked loop."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jointvision import stopping
from jointvision.stopping import Stopped


@pytest.fixture
def handlers():
    restore = stopping.install()
    yield
    restore()


def _send(sig: int) -> None:
    os.kill(os.getpid(), sig)
    time.sleep(0.01)  # the handler runs at the next bytecode boundary of the main thread


class TestStopped:
    def test_name_and_exit_code(self):
        exc = Stopped(signal.SIGTERM)
        assert isinstance(exc, KeyboardInterrupt)
        assert (exc.name, exc.exit_code) == ("SIGTERM", 128 + 15)


class TestInstall:
    @pytest.mark.parametrize("sig", stopping.STOP_SIGNALS)
    def test_each_signal_raises_stopped(self, handlers, sig):
        with pytest.raises(Stopped) as info:
            _send(sig)
        assert info.value.signum == sig

    def test_restore_puts_the_previous_handler_back(self):
        seen = []
        old = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
        try:
            restore = stopping.install()
            assert signal.getsignal(signal.SIGTERM) is not old
            restore()
            _send(signal.SIGTERM)
            assert seen == [signal.SIGTERM]
        finally:
            signal.signal(signal.SIGTERM, old)

    def test_an_ignored_signal_stays_ignored(self):
        old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
        try:
            restore = stopping.install()
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            restore()
        finally:
            signal.signal(signal.SIGHUP, old)


class TestChecked:
    def test_a_signal_waits_for_the_next_check(self, handlers):
        done = []
        with stopping.checked():
            _send(signal.SIGTERM)
            done.append("rest of the step")  # not cut short
            assert stopping.pending() == signal.SIGTERM
            with pytest.raises(Stopped) as info:
                stopping.check()
        assert done == ["rest of the step"] and info.value.name == "SIGTERM"
        assert stopping.pending() is None

    def test_a_second_signal_is_raised_at_once(self, handlers):
        with stopping.checked():
            _send(signal.SIGINT)
            with pytest.raises(Stopped) as info:
                _send(signal.SIGTERM)
        assert info.value.name == "SIGTERM"
        assert stopping.pending() is None

    def test_check_without_a_signal_does_nothing(self):
        stopping.check()


def test_sigterm_ends_a_tracking_run_with_every_row_whole(tmp_path: Path):
    out = tmp_path / "angles.csv"
    proc = subprocess.Popen([sys.executable, "-m", "jointvision", "track", "sim", "--realtime", "--sim-duration-s",
                             "60", "--out", str(out)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 2000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "interrupted by SIGTERM" in stderr and "Traceback" not in stderr
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    assert len(lines) > 5 and all(len(line.split(",")) == len(header) for line in lines[1:])


class TestShielded:
    def test_signals_are_collected_and_the_third_raises_at_once(self, handlers):
        with stopping.checked():
            _send(signal.SIGTERM)  # waiting for the loop's next check when the stop begins
            with stopping.shielded() as got:
                assert got == [signal.SIGTERM] and stopping.pending() is None
                _send(signal.SIGINT)
                assert got == [signal.SIGTERM, signal.SIGINT]
                with pytest.raises(Stopped) as info:
                    _send(signal.SIGHUP)
                assert info.value.signum == signal.SIGHUP
            stopping.check()  # nothing left waiting
        assert stopping.name(signal.SIGTERM) == "SIGTERM"
