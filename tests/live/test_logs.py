"""The standard logs: MCAP with Foxglove schemas and a ROS 2 bag, read back with their own readers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jointvision.app import inputs as inputs_app
from jointvision.app import live as live_app
from jointvision.app import track as track_app
from jointvision.errors import ConfigError
from jointvision.io.sinks import read_angles_csv

from .live_frames import FrameList, sim_track

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("rosbags")


def run(tmp_path, **live):
    frames, _, _, camera, model = sim_track()
    inp = inputs_app.Input(FrameList(frames), camera, kind="sim")
    opts = live_app.LiveOptions(**live)
    rows = track_app.track_file(inp, model, tmp_path / "a.csv", live=opts, overwrite=live.get("overwrite", False))
    return rows, read_angles_csv(tmp_path / "a.csv"), model


class TestMcap:
    def test_read_back(self, tmp_path):
        from mcap_protobuf.decoder import DecoderFactory

        rows, csv_rows, _ = run(tmp_path, mcap=tmp_path / "run.mcap")
        frames, ests, _, camera, _ = sim_track()
        with open(tmp_path / "run.mcap", "rb") as fh:
            reader = mcap_reader.make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            topics = {c.topic: (summary.schemas[c.schema_id].name, summary.statistics.channel_message_counts[c.id])
                      for c in summary.channels.values()}
            n = len(rows)
            assert topics["/camera/image"][0] == "foxglove.CompressedImage"
            assert 0 < topics["/camera/image"][1] <= n  # an image the encoder cannot take in time is dropped
            assert topics["/camera/calibration"] == ("foxglove.CameraCalibration", 1)
            assert topics["/joint/angle"] == ("jointvision.JointAngle", n)
            assert topics["/tf"][0] == "foxglove.FrameTransform"
            images, angles, tfs = [], [], []
            for _, channel, _, msg in reader.iter_decoded_messages(topics=["/camera/image", "/tf"]):
                {"/camera/image": images, "/tf": tfs}[channel.topic].append(msg)
            for schema, channel, message in reader.iter_messages(topics=["/joint/angle"]):
                assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
                angles.append(json.loads(message.data))
        import simplejpeg

        img = simplejpeg.decode_jpeg(images[0].data, colorspace="GRAY")[:, :, 0]
        assert images[0].format == "jpeg" and img.shape == frames[0].image.shape
        assert np.mean(np.abs(img.astype(float) - frames[0].image)) < 3.0  # JPEG at quality 80
        for msg, row in zip(angles, csv_rows, strict=True):
            assert msg["frame"] == int(row["frame"])
            if row["angle_deg"]:
                assert msg["position"][0] == pytest.approx(math.radians(float(row["angle_deg"])), abs=1e-6)
            else:
                assert msg["position"] == [None] and not msg["valid"]
        # the proximal marker's pose, in metres, as the estimator found it; only for frames whose poses are valid
        from jointvision.live.logs import pose_valid

        valid = [e for e, r in zip(ests, rows, strict=True) if e is not None and e.cam_T_prox is not None
                 and pose_valid(r)]
        first = valid[0]
        prox = [t for t in tfs if t.child_frame_id == "proximal_marker"]
        assert len(prox) == len(valid) > 0
        tf = prox[0]
        assert tf.parent_frame_id == "camera_optical_frame" and images[0].frame_id == "camera_optical_frame"
        np.testing.assert_allclose([tf.translation.x, tf.translation.y, tf.translation.z],
                                   first.cam_T_prox[:3, 3] / 1000.0, atol=1e-9)
        q = np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w])
        x, y, z, w = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R, first.cam_T_prox[:3, :3], atol=1e-9)

    def test_joint_states_as_ros2(self, tmp_path):
        """/joint_states in the MCAP: sensor_msgs/msg/JointState with its ros2msg schema, CDR, as in the bag (the
        same messages byte for byte); decoded with rosbags' own CDR reader from the schema's text."""
        from rosbags.rosbag2 import Reader
        from rosbags.typesys import Stores, get_typestore
        from rosbags.typesys.msg import get_types_from_msg

        rows, csv_rows, _ = run(tmp_path, mcap=tmp_path / "run.mcap", rosbag=tmp_path / "bag")
        with open(tmp_path / "run.mcap", "rb") as fh:
            got = [(s, c, m) for s, c, m in mcap_reader.make_reader(fh).iter_messages(topics=["/joint_states"])]
        schema, channel = got[0][0], got[0][1]
        assert (schema.name, schema.encoding, channel.message_encoding) == ("sensor_msgs/msg/JointState", "ros2msg",
                                                                         "cdr")
        store = get_typestore(Stores.EMPTY)  # the types from the file's schema alone
        text = schema.data.decode()
        for part in text.split("=" * 80 + "\n"):
            name = part.split("\n", 1)[0][len("MSG: "):] if part.startswith("MSG: ") else schema.name
            body = part.split("\n", 1)[1] if part.startswith("MSG: ") else part
            store.register(get_types_from_msg(body, name if "/msg/" in name else name.replace("/", "/msg/")))
        with_angle = [r for r in csv_rows if r["angle_deg"]]
        assert len(got) == len(with_angle) > 0
        for (_, _, m), r in zip(got, with_angle, strict=True):
            js = store.deserialize_cdr(m.data, "sensor_msgs/msg/JointState")
            assert js.header.frame_id == "camera_optical_frame" and list(js.name) == ["joint"]
            assert js.position[0] == pytest.approx(math.radians(float(r["angle_deg"])), abs=1e-6)  # the CSV: 6 digits
            assert js.header.stamp.sec * 10**9 + js.header.stamp.nanosec == m.log_time
        with Reader(tmp_path / "bag") as bag:
            raw = [(t, bytes(d)) for _, t, d in bag.messages()]
        assert raw == [(m.log_time, bytes(m.data)) for _, _, m in got]

    def test_no_tf_for_an_ambiguous_pose(self, tmp_path):
        from jointvision.joint.status import Status
        from jointvision.live.logs import McapSink

        frames, ests, rows, camera, model = sim_track()
        k = next(i for i, e in enumerate(ests) if e is not None and e.cam_T_prox is not None)
        sink = McapSink(tmp_path / "a.mcap", camera, model)
        for status in (Status.AMBIGUOUS, Status.OK, Status.MISSING_DISTAL):
            row = rows[k]
            row = type(row)(**{**row.__dict__, "status": status})
            sink.put(None, ests[k], row)
        sink.close()
        with open(tmp_path / "a.mcap", "rb") as fh:
            tfs = list(mcap_reader.make_reader(fh).iter_messages(topics=["/tf"]))
        assert len(tfs) == (3 if ests[k].cam_T_dist is not None else 2)  # the OK frame's transforms only

    def test_exists_needs_overwrite(self, tmp_path):
        (tmp_path / "run.mcap").write_bytes(b"old")
        with pytest.raises(ConfigError, match="exists"):
            run(tmp_path, mcap=tmp_path / "run.mcap")
        assert (tmp_path / "run.mcap").read_bytes() == b"old"
        assert not (tmp_path / "a.csv").exists()  # checked before any work


class TestRosbag:
    def test_read_back(self, tmp_path):
        from rosbags.rosbag2 import Reader
        from rosbags.typesys import Stores, get_typestore

        _, csv_rows, _ = run(tmp_path, rosbag=tmp_path / "bag", joint_name="elbow")
        store = get_typestore(Stores.ROS2_HUMBLE)
        with Reader(tmp_path / "bag") as bag:
            msgs = [(c.topic, c.msgtype, store.deserialize_cdr(raw, c.msgtype)) for c, _, raw in bag.messages()]
        expected = [float(r["angle_deg"]) for r in csv_rows if r["angle_deg"]]
        assert len(msgs) == len(expected) > 0
        assert {(t, m) for t, m, _ in msgs} == {("/joint_states", "sensor_msgs/msg/JointState")}
        for (_, _, m), angle in zip(msgs, expected, strict=True):
            assert list(m.name) == ["elbow"]
            assert m.position[0] == pytest.approx(math.radians(angle), abs=1e-6)
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, _, m in msgs]
        assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folder left

    def test_overwrite_only_a_bag(self, tmp_path):
        other = tmp_path / "notabag"
        other.mkdir()
        (other / "precious.txt").write_text("keep")
        with pytest.raises(ConfigError, match="exists"):
            run(tmp_path, rosbag=other)
        with pytest.raises(ConfigError, match="no ROS 2 bag"):
            run(tmp_path, rosbag=other, overwrite=True)
        assert (other / "precious.txt").read_text() == "keep"
        run(tmp_path, rosbag=tmp_path / "bag")
        run(tmp_path, rosbag=tmp_path / "bag", overwrite=True)  # a bag may be replaced
        assert (tmp_path / "bag" / "metadata.yaml").exists()


class TestExtraMissing:
    def test_message_names_the_extra(self, monkeypatch, tmp_path, capsys):
        import sys

        from jointvision.cli import main

        monkeypatch.setitem(sys.modules, "mcap.writer", None)  # as if the extra were not installed
        code = main(["track", "sim", "--sim-duration-s", "0.1", "--mcap", str(tmp_path / "run.mcap")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1
        assert err[0].startswith("error: --mcap needs") and "jointvision[live]" in err[0]
        assert not (tmp_path / "run.mcap").exists()


def test_json_schema_is_json():
    from jointvision.live.logs import ANGLE_SCHEMA

    assert json.loads(json.dumps(ANGLE_SCHEMA))["title"] == "jointvision.JointAngle"
