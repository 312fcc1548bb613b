"""Standard robotics logs of a track: MCAP with Foxglove schemas (``--mcap run.mcap``) and a ROS 2 bag of
``sensor_msgs/msg/JointState`` (``--rosbag run_bag``).

MCAP topics (log time = the frame's own time on the session clock, ``messages.SessionClock``, Unix ns):

- ``/camera/image``: ``foxglove.CompressedImage`` (protobuf), the frame as JPEG;
- ``/camera/calibration``: ``foxglove.CameraCalibration`` (protobuf), the camera, once;
- ``/tf``: ``foxglove.FrameTransform`` (protobuf), ``camera_optical_frame`` -> ``proximal_marker`` and
  ``camera_optical_frame`` -> ``distal_marker`` (the fitted poses, m), ``proximal_marker`` -> ``hinge`` (z along
  the hinge axis, turned by the angle), only for frames whose poses are valid (``pose_valid``: status ``ok`` or
  ``out_of_limits``, not an ambiguous pair);
- ``/joint/angle``: ``jointvision.JointAngle`` (JSON), the JointState-shaped message of ``messages``;
- ``/joint_states``: ``sensor_msgs/msg/JointState`` (``ros2msg`` schema, CDR), as in the bag: for every frame with
  an angle, so that ROS panels (Foxglove's joint states, a URDF's 3D view) read it.

The camera frame is OpenCV's (x right, y down, z forward), named as ROS names optical frames (REP 103).

Both are written on a thread of their own from a bounded queue: the estimator never waits for the disk or the
JPEG encoder. Frames whose image cannot be encoded in time are logged without it (counted as dropped images);
when even the queue of messages is full, frames are dropped and counted. The MCAP file is written in chunks as
it goes, the bag in a temporary folder beside its name, moved into place when complete; both are flushed to the
disk once a second (``FLUSH_EVERY_S``). A stop signal finishes both (``app.live.close_sinks``); after ``kill -9``
``jointvision recover`` (``recover``) makes whole files of what was flushed.
"""

from __future__ import annotations

import json
import math
import shutil
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera.io import ros_distortion_model
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..io.frame import Frame
from ..io.sinks import TrackRow
from ..joint.estimator import JointEstimate
from ..joint.model import JointModel
from ..joint.status import Status
from . import require
from .messages import CAMERA_FRAME, JointStateFormatter, SessionClock
from .publish import encode
from .queues import SinkStats, Worker

#: frames waiting for their JPEG; beyond this a frame is logged without its image
MAX_PENDING_IMAGES = 4
#: messages waiting for the disk; beyond this frames are dropped
MAX_PENDING = 2048
JPEG_QUALITY = 80
#: the ROS 2 message type of /joint_states
JOINT_STATE = "sensor_msgs/msg/JointState"
#: the logs are flushed to the disk this often (s): after ``kill -9``, ``jointvision recover`` gets everything
#: up to the last flush
FLUSH_EVERY_S = 1.0

ANGLE_SCHEMA = {
    "title": "jointvision.JointAngle",
    "description": "The joint angle of one frame, shaped like sensor_msgs/JointState (position rad, velocity "
                   "rad/s), with its uncertainty and flags",
    "type": "object",
    "properties": {
        "header": {"type": "object"},
        "stamp": {"type": "number"},
        "seq": {"type": "integer"},
        "frame": {"type": "integer"},
        "t_s": {"type": "number"},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": ["number", "null"]}},
        "velocity": {"type": "array", "items": {"type": ["number", "null"]}},
        "effort": {"type": "array", "items": {"type": "number"}},
        "sigma": {"type": "array", "items": {"type": ["number", "null"]}},
        "valid": {"type": "boolean"},
        "status": {"type": "string"},
        "flags": {"type": "array", "items": {"type": "string"}},
        "angle_deg": {"type": ["number", "null"]},
        "sigma_deg": {"type": ["number", "null"]},
        "rate_deg_s": {"type": ["number", "null"]},
        "latency_ms": {"type": ["number", "null"]},
        "processed_time_s": {"type": ["number", "null"]},
    },
}


@dataclass
class _Item:
    row: TrackRow
    message: dict
    stamp_ns: int
    image: np.ndarray | None
    cam_T_prox: np.ndarray | None
    cam_T_dist: np.ndarray | None


def _ns(stamp_s: float) -> int:
    return max(0, int(round(stamp_s * 1e9)))


def hinge_T(model: JointModel, angle_deg: float) -> np.ndarray:
    """prox_T_hinge, 4x4, mm: origin at the hinge point (the marker's origin when not located), z along the
    hinge axis, turned about it by ``angle_deg``."""
    from scipy.spatial.transform import Rotation

    z = np.asarray(model.angle_axis, float)
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(z * math.radians(angle_deg)).as_matrix() @ R
    if model.hinge_point_mm is not None:
        T[:3, 3] = model.hinge_point_mm
    return T


#: the statuses whose marker poses are logged on /tf (not an ambiguous pair, not a held or predicted one)
POSE_STATUSES = frozenset({Status.OK, Status.OUT_OF_LIMITS})


def pose_valid(row: TrackRow) -> bool:
    """Whether the frame's own marker poses are good to show (its per-frame status, before any filter)."""
    return (row.status_raw or str(row.status)) in POSE_STATUSES


def joint_state_cdr(store: object, t_ns: int, m: dict) -> bytes:
    """A JointState-shaped message (``messages``) as a ROS 2 ``sensor_msgs/msg/JointState``, CDR encoded."""
    T = store.types  # type: ignore[attr-defined]
    sec, nsec = divmod(t_ns, 1_000_000_000)
    vel = m["velocity"][0]
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                        frame_id=m["header"]["frame_id"]),
        name=list(m["name"]),
        position=np.array(m["position"], dtype=np.float64),
        velocity=np.array([] if vel is None else [vel], dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )
    return bytes(store.serialize_cdr(msg, JOINT_STATE))  # type: ignore[attr-defined]


class McapSink:
    """``--mcap PATH``: the track as an MCAP file that opens in Foxglove (see the module's table)."""

    def __init__(self, path: str | Path, camera: CameraModel, model: JointModel, joint_name: str = "joint",
                 clock: SessionClock | None = None) -> None:
        mcap_writer = require("mcap.writer", "--mcap")
        require("mcap_protobuf", "--mcap")
        require("foxglove_schemas_protobuf", "--mcap")
        typesys = require("rosbags.typesys", "--mcap")
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from mcap_protobuf.schema import register_schema
        from scipy.spatial.transform import Rotation  # noqa: F401 - imported here, not on the first frame
        from simplejpeg import encode_jpeg  # noqa: F401

        self.path = Path(path)
        self.camera, self.model = camera, model
        self.stats = SinkStats("mcap")
        self.images_dropped = 0
        self.format = JointStateFormatter(joint_name, clock=clock)
        w = self._open_writer(mcap_writer)
        try:
            self._w = w
            self._types = {"image": CompressedImage, "calibration": CameraCalibration, "tf": FrameTransform}
            self._channels = {}
            for key, topic, typ in (("image", "/camera/image", CompressedImage),
                                    ("calibration", "/camera/calibration", CameraCalibration),
                                    ("tf", "/tf", FrameTransform)):
                self._channels[key] = w.register_channel(topic=topic, message_encoding="protobuf",
                                                         schema_id=register_schema(w, typ))
            angle_schema = w.register_schema(name="jointvision.JointAngle", encoding="jsonschema",
                                             data=json.dumps(ANGLE_SCHEMA).encode())
            self._channels["angle"] = w.register_channel(topic="/joint/angle", message_encoding="json",
                                                         schema_id=angle_schema)
            self._store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
            msgdef, _ = self._store.generate_msgdef(JOINT_STATE, ros_version=2)
            state_schema = w.register_schema(name=JOINT_STATE, encoding="ros2msg", data=msgdef.encode())
            self._channels["joint_states"] = w.register_channel(topic="/joint_states", message_encoding="cdr",
                                                                schema_id=state_schema)
            self._seq = dict.fromkeys(self._channels, 0)
            self._calibrated = False
            self._pending_images = 0
            self._pending_lock = threading.Lock()
            self._flushed_s = time.monotonic()
            self._worker: Worker[_Item] = Worker("mcap", self._handle, MAX_PENDING)
        except BaseException:  # a stop signal, a full disk: nothing half begun is left behind
            self._discard()
            raise

    def _open_writer(self, mcap_writer: object) -> object:
        """The MCAP writer, started (``FoxgloveServer`` gives one that writes to its clients instead)."""
        try:
            self._fh = self.path.open("wb")
        except OSError as exc:
            raise ConfigError(f"cannot write {self.path}: {exc.strerror}") from None
        w = mcap_writer.Writer(self._fh, chunk_size=512 * 1024,  # type: ignore[attr-defined]
                               compression=mcap_writer.CompressionType.NONE)  # type: ignore[attr-defined]
        try:
            w.start(profile="", library="jointvision")
        except BaseException:
            self._discard()
            raise
        return w

    def _discard(self) -> None:
        """The file begun, closed and removed (a sink that could not be opened)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            self.path.unlink(missing_ok=True)

    @property
    def where(self) -> str:
        return f"logging to {self.path} (MCAP, Foxglove schemas)"

    # ---- the estimator's side
    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        image = None
        if frame is not None and frame.image is not None:
            with self._pending_lock:
                if self._pending_images < MAX_PENDING_IMAGES:
                    image = frame.image
                    self._pending_images += 1
                else:
                    self.images_dropped += 1
        message = self.format.message(row)
        item = _Item(row, message, _ns(message["stamp"]), image,
                     None if est is None else est.cam_T_prox, None if est is None else est.cam_T_dist)
        if not self._worker.put(item):
            self.stats.dropped += 1
            if image is not None:
                with self._pending_lock:
                    self._pending_images -= 1

    # ---- the writer's side
    def _write(self, key: str, data: bytes, t_ns: int) -> None:
        self._w.add_message(channel_id=self._channels[key], log_time=t_ns, publish_time=t_ns, data=data,
                            sequence=self._seq[key])
        self._seq[key] += 1

    def _stamp(self, msg: object, t_ns: int) -> None:
        msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 1_000_000_000)

    def _transform(self, t_ns: int, parent: str, child: str, T: np.ndarray, scale_m: float = 1e-3) -> None:
        from scipy.spatial.transform import Rotation

        msg = self._types["tf"]()
        self._stamp(msg, t_ns)
        msg.parent_frame_id, msg.child_frame_id = parent, child
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) * scale_m for v in T[:3, 3])
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
        self._write("tf", msg.SerializeToString(), t_ns)

    def _handle(self, item: _Item) -> None:
        t = item.stamp_ns
        if item.image is not None:
            import simplejpeg

            img = item.image
            try:
                if not self._calibrated:
                    self._calibration(t, img.shape[1], img.shape[0])
                pixels = img[:, :, None] if img.ndim == 2 else img
                jpeg = simplejpeg.encode_jpeg(np.ascontiguousarray(pixels), quality=JPEG_QUALITY,
                                              colorspace="GRAY" if pixels.shape[2] == 1 else "BGR")
            finally:
                with self._pending_lock:
                    self._pending_images -= 1
            msg = self._types["image"]()
            self._stamp(msg, t)
            msg.frame_id, msg.data, msg.format = CAMERA_FRAME, jpeg, "jpeg"
            self._write("image", msg.SerializeToString(), t)
        if pose_valid(item.row):  # an ambiguous or missing pose is not drawn in the 3D panel
            if item.cam_T_prox is not None:
                self._transform(t, CAMERA_FRAME, "proximal_marker", item.cam_T_prox)
                if item.row.has_angle:
                    self._transform(t, "proximal_marker", "hinge", hinge_T(self.model, item.row.angle_deg))
            if item.cam_T_dist is not None:
                self._transform(t, CAMERA_FRAME, "distal_marker", item.cam_T_dist)
        if item.message["valid"]:
            self._write("joint_states", joint_state_cdr(self._store, t, item.message), t)
        self._write("angle", encode(item.message), t)  # last: a frame's messages are all out once this is
        self.stats.sent += 1
        now = time.monotonic()
        if now - self._flushed_s >= FLUSH_EVERY_S:
            self._w.flush()  # the chunk so far to the disk
            self._flushed_s = now

    def _calibration(self, t_ns: int, width: int, height: int) -> None:
        cam = self.camera.for_image(width, height)
        model = ros_distortion_model(cam)
        if model is None:  # 12 or 14 terms: no model Foxglove knows, so no calibration rather than a wrong one
            self._calibrated = True
            return
        msg = self._types["calibration"]()
        self._stamp(msg, t_ns)
        msg.frame_id, msg.width, msg.height = CAMERA_FRAME, width, height
        msg.distortion_model = model
        msg.D.extend(float(v) for v in cam.dist)
        msg.K.extend(float(v) for v in cam.K.reshape(-1))
        msg.R.extend([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
        msg.P.extend(float(v) for v in np.hstack([cam.K, np.zeros((3, 1))]).reshape(-1))
        self._write("calibration", msg.SerializeToString(), t_ns)
        self._calibrated = True

    def close(self) -> None:
        if self._fh is None:
            return
        self._worker.finish()
        if self.images_dropped:
            self.stats.note = f"{self.images_dropped} frames without their image"
        try:
            self._w.finish()
        finally:
            self._fh.close()
            self._fh = None
        if self._worker.error is not None:
            raise ConfigError(f"cannot write {self.path}: {self._worker.error}")


def bag_is_replaceable(path: Path) -> bool:
    """Whether ``path`` is a ROS 2 bag folder (its metadata.yaml and storage files only): --overwrite may
    replace it, never another folder."""
    if not path.is_dir():
        return False
    names = {p.name for p in path.iterdir()}
    return "metadata.yaml" in names and all(n == "metadata.yaml" or n.endswith((".db3", ".mcap", ".zstd"))
                                            for n in names)


class RosbagSink:
    """``--rosbag FOLDER``: a ROS 2 bag (sqlite3 storage) with ``/joint_states`` as ``sensor_msgs/msg/JointState``
    (position rad, velocity rad/s; frames without an angle are left out: a JointState has no way to say
    'unknown'), written with ``rosbags`` (no ROS install needed)."""

    topic = "/joint_states"

    def __init__(self, path: str | Path, joint_name: str = "joint", overwrite: bool = False,
                 clock: SessionClock | None = None) -> None:
        rosbag2 = require("rosbags.rosbag2", "--rosbag")
        typesys = require("rosbags.typesys", "--rosbag")
        self.path = Path(path)
        if self.path.exists() and not (overwrite and bag_is_replaceable(self.path)):
            raise ConfigError(f"output {self.path} exists" + (" and is no ROS 2 bag: choose another --rosbag"
                                                               if overwrite else
                                                               ": give --overwrite to replace it, or another --rosbag"))
        self.overwrite = overwrite
        # written as <folder>/.<name>.<random>.partial/<name>, moved into place when complete
        self._tmp_dir = self.path.with_name(f".{self.path.name}.{uuid.uuid4().hex[:8]}.partial")
        self._tmp = self._tmp_dir / self.path.name
        self.stats = SinkStats("rosbag")
        self.format = JointStateFormatter(joint_name, clock=clock)
        self._store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
        self._types = self._store.types
        self._writer = rosbag2.Writer(self._tmp, version=8)
        self._writer_error = rosbag2.WriterError
        self._closed = False
        try:
            self._worker: Worker[tuple[int, dict]] = Worker("rosbag", self._handle, MAX_PENDING, self._open,
                                                            self._writer.close)
        except (OSError, rosbag2.WriterError) as exc:
            raise ConfigError(f"cannot write {self.path}: {exc}") from None

    def _open(self) -> None:  # on the worker's thread: sqlite objects belong to the thread that made them
        self._tmp_dir.mkdir()
        self._writer.open()
        self._conn = self._writer.add_connection(self.topic, "sensor_msgs/msg/JointState", typestore=self._store)
        self._writer.storage.conn.commit()  # the bag's tables and topic: recoverable from the start
        self._flushed_s = time.monotonic()

    @property
    def where(self) -> str:
        return f"writing the ROS 2 bag {self.path} ({self.topic}, sensor_msgs/msg/JointState)"

    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        message = self.format.message(row)
        if not message["valid"]:
            return
        if not self._worker.put((_ns(message["stamp"]), message)):
            self.stats.dropped += 1

    def _handle(self, item: tuple[int, dict]) -> None:
        t_ns, m = item
        self._writer.write(self._conn, t_ns, joint_state_cdr(self._store, t_ns, m))
        self.stats.sent += 1
        now = time.monotonic()
        if now - self._flushed_s >= FLUSH_EVERY_S:
            self._writer.storage.conn.commit()  # sqlite3: the messages so far to the disk
            self._flushed_s = now

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._worker.finish()
        try:
            if self._worker.error is not None:
                raise ConfigError(f"cannot write {self.path}: {self._worker.error}")
            if self.path.exists() and self.overwrite and bag_is_replaceable(self.path):
                shutil.rmtree(self.path)
            self._tmp.rename(self.path)
            self._tmp_dir.rmdir()
        except OSError as exc:
            raise ConfigError(f"cannot write {self.path}: {exc.strerror or exc} (the bag so far is in "
                              f"{self._tmp})") from None
