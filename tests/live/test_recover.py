"""``jointvision recover``: an MCAP cut short is read up to its last whole record and written whole again; bad
input is one line and exit code 2."""

from __future__ import annotations

import pytest

from jointvision.cli import main
from jointvision.live.recover import PARTIAL_BAG, partial_bag_target, recover_mcap

mcap_writer = pytest.importorskip("mcap.writer")
mcap_reader = pytest.importorskip("mcap.reader")


def cut_mcap(path, flushed: int, more: int) -> None:
    """An MCAP with ``flushed`` messages on the disk and ``more`` after them still in a chunk being written, cut
    there as by ``kill -9``."""
    with path.open("wb") as fh:
        w = mcap_writer.Writer(fh, compression=mcap_writer.CompressionType.NONE)
        w.start(library="test")
        schema = w.register_schema("s", "jsonschema", b"{}")
        channel = w.register_channel("/a", "json", schema)
        for i in range(flushed):
            w.add_message(channel, 10**9 + i * 10**8, b'{"i": %d}' % i, 10**9 + i * 10**8, i)
        w.flush()
        for i in range(more):
            w.add_message(channel, 2 * 10**9 + i, b"{}", 2 * 10**9 + i)
        size = fh.tell()
    data = path.read_bytes()[:size]
    path.write_bytes(data + b"\x06\x40\x00")  # and a record begun but cut


def test_mcap_cut_short(tmp_path):
    src = tmp_path / "run.mcap"
    cut_mcap(src, 25, 7)
    with src.open("rb") as fh, pytest.raises(Exception):  # noqa: B017, PT011 - no footer: the reader gives up
        mcap_reader.make_reader(fh).get_summary().statistics  # noqa: B018
    before = src.read_bytes()
    res = recover_mcap(src)
    assert src.read_bytes() == before and res.out == tmp_path / "run-recovered.mcap"
    assert res.messages == 25 and res.duration_s == pytest.approx(2.4)
    with res.out.open("rb") as fh:
        reader = mcap_reader.make_reader(fh)
        assert reader.get_summary().statistics.message_count == 25
        got = [m.data for *_, m in reader.iter_messages()]
    assert got == [b'{"i": %d}' % i for i in range(25)]


def test_partial_bag_names(tmp_path):
    assert PARTIAL_BAG.match(".run_bag.1a2b3c4d.partial").group("name") == "run_bag"
    assert partial_bag_target(tmp_path / ".run_bag.1a2b3c4d.partial") == tmp_path / "run_bag"
    assert partial_bag_target(tmp_path / ".run_bag.1a2b3c4d.partial" / "run_bag") == tmp_path / "run_bag"


@pytest.mark.parametrize(("make", "message"), [
    (lambda p: None, "does not exist"),
    (lambda p: p.write_text("hello"), "not an MCAP file"),
    (lambda p: p.mkdir(), "not the temporary folder of a ROS 2 bag"),
    (lambda p: (p.mkdir(), (p / "metadata.yaml").write_text("x")), "is a whole ROS 2 bag"),
])
def test_bad_input(tmp_path, capsys, make, message):
    path = tmp_path / "x"
    make(path)
    code = main(["recover", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err


def test_output_exists(tmp_path, capsys):
    cut_mcap(tmp_path / "run.mcap", 3, 0)
    (tmp_path / "run-recovered.mcap").write_text("keep")
    assert main(["recover", str(tmp_path / "run.mcap")]) == 2
    assert "--overwrite" in capsys.readouterr().err and (tmp_path / "run-recovered.mcap").read_text() == "keep"
    assert main(["recover", str(tmp_path / "run.mcap"), "--overwrite"]) == 0
    assert "3 messages recovered" in capsys.readouterr().out
