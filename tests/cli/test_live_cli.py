"""'jointvision track' with the live options: streams and logs from the command line, bad options in one line,
and the pacing of --realtime."""

from __future__ import annotations

import json
import socket

import pytest

from jointvision.cli import main
from jointvision.io.frame import Frame
from jointvision.io.threads import Paced
from tests.live.live_frames import free_port

pytest.importorskip("zmq")



def test_track_streams_and_logs(tmp_path, capsys):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    code = main(["track", "sim", "--sim-duration-s", "0.1", "--out", str(tmp_path / "a.csv"),
                 "--udp", f"127.0.0.1:{rx.getsockname()[1]}", "--publish", f"tcp://127.0.0.1:{free_port()}",
                 "--mcap", str(tmp_path / "run.mcap"), "--rosbag", str(tmp_path / "bag"), "--joint-name", "j1"])
    err = capsys.readouterr().err
    assert code == 0
    first = json.loads(rx.recv(65536))
    assert first["name"] == ["j1"] and first["frame"] == 0
    rx.close()
    for line in ("publish: 3 sent, 0 dropped", "udp: 3 sent, 0 dropped", "mcap: 3 sent, 0 dropped"):
        assert line in err
    assert (tmp_path / "run.mcap").stat().st_size > 0 and (tmp_path / "bag" / "metadata.yaml").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--udp", "localhost"], "--udp 'localhost': give HOST:PORT"),
    (["--publish", "localhost:5556"], "give a ZeroMQ endpoint"),
    (["--port", "70000", "--serve"], "--port"),
    (["--serve", "--host", "192.0.2.1"], "--host '192.0.2.1': not an address of this computer"),
    (["--camera-latency-ms", "-5"], "--camera-latency-ms must be"),
    (["--serve", "--host", ""], "--host '': give an address"),
    (["--publish", "tcp://127.0.0.1:99999"], "with a port 1-65535"),
    (["--publish", "tcp://127.0.0.1:0"], "with a port 1-65535"),
    (["--publish", "tcp://127.0.0.1:*"], "with a port 1-65535"),
    (["--serve", "--port", "0"], "--port"),
])
def test_bad_live_options(args, message, capsys, tmp_path):
    code = main(["track", "sim", "--sim-duration-s", "0.1", "--record-dir", str(tmp_path / "rec"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: ") and message in err[0]


def test_serve_port_in_use_tracking_goes_on(capsys, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = main(["track", "sim", "--sim-duration-s", "0.1", "--serve", "--port", str(port),
                     "--record-dir", str(tmp_path / "rec"), "--out", str(tmp_path / "a.csv")])
    out, err = capsys.readouterr()
    assert code == 0 and f"--port {port} is in use" in err and "live view on http://127.0.0.1:" in err
    assert "3 frames" in out and (tmp_path / "a.csv").read_text().count("\n") == 4  # header and 3 rows


class TestPaced:
    def test_frames_released_at_their_time_stamps(self):
        clock = [100.0]
        slept = []

        def sleep(s):
            slept.append(round(s, 9))
            clock[0] += s

        frames = [Frame(None, t, i, arrival_s=0.0) for i, t in enumerate([0.0, 0.1, 0.15, 0.15, 0.5])]
        paced = Paced(frames, lambda: clock[0], sleep)
        out = list(paced)
        assert [round(f.arrival_s - 100.0, 9) for f in out] == [0.0, 0.1, 0.15, 0.15, 0.5]
        assert slept == [0.1, 0.05, 0.35] and paced.dropped_total == 0

    def test_a_slow_consumer_gets_the_newest_frame(self):
        """30 frames at 10 fps, 0.25 s of work per frame: as from a camera, every frame taken is the newest one
        out, the others are dropped and counted, and the whole takes the source's 2.9 s."""
        clock = [0.0]

        def sleep(s):
            clock[0] += s

        frames = [Frame(None, i / 10, i, arrival_s=0.0) for i in range(30)]
        taken = []
        paced = Paced(frames, lambda: clock[0], sleep)
        for f in paced:
            taken.append((f.index, round(f.arrival_s, 9), round(clock[0], 9), f.dropped))
            clock[0] += 0.25
        for index, arrival, now, _ in taken:
            assert arrival == pytest.approx(index / 10) and now - arrival < 0.1 + 1e-9  # the newest one out
        assert taken[-1][0] == 29 and clock[0] - 0.25 <= 2.9 + 0.1  # within a frame of the source's length
        assert sum(d for *_, d in taken) + len(taken) == 30 == paced.dropped_total + len(taken)
        assert 10 <= len(taken) <= 13

    def test_a_slow_source_is_late_never_dropped_from(self):
        """A source that takes 0.25 s to make each 0.1 s frame (the simulator's renderer on a busy machine):
        nothing is read ahead, so nothing is dropped; each frame is out when made."""
        clock = [0.0]

        class Slow:
            def __iter__(self):
                for i in range(10):
                    clock[0] += 0.25
                    yield Frame(None, i / 10, i, arrival_s=clock[0])

            def ready(self):
                return False

        paced = Paced(Slow(), lambda: clock[0], lambda s: clock.__setitem__(0, clock[0] + s))
        out = [(f.index, f.arrival_s) for f in paced]
        assert [i for i, _ in out] == list(range(10)) and paced.dropped_total == 0
        assert [a for _, a in out] == pytest.approx([0.25 * (i + 1) for i in range(10)])


def test_an_existing_mcap_named(tmp_path, capsys):
    (tmp_path / "run.mcap").write_text("keep")
    code = main(["track", "sim", "--sim-duration-s", "0.1", "--mcap", str(tmp_path / "run.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == [f"error: output {tmp_path / 'run.mcap'} exists: give --overwrite to replace it, "
                                 "or another --mcap"]
    assert (tmp_path / "run.mcap").read_text() == "keep"


def test_no_mcap_begun_when_the_bag_cannot_be(tmp_path, capsys, monkeypatch):
    """The extras of every output are checked before any is opened: a missing rosbags leaves no empty MCAP."""
    import sys

    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)  # import fails as for a package not installed
    code = main(["track", "sim", "--sim-duration-s", "0.1", "--mcap", str(tmp_path / "run.mcap"),
                 "--rosbag", str(tmp_path / "bag")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--rosbag needs the optional package 'rosbags'" in err[0]
    assert not list(tmp_path.iterdir())
