"""The real-time path: compressed frames decoded straight to grey, reading on its own thread, live cameras that
always give the newest frame, latency columns, and damaged or changing videos flagged rather than fatal."""

from __future__ import annotations

import csv
import threading
import time

import cv2
import numpy as np
import pytest

from jointvision.cli import main
from jointvision.io.capture import CameraCapture, CameraSettings
from jointvision.io.decode import AvVideo, MjpegVideo
from jointvision.io.frame import Frame
from jointvision.io.threads import Latest, Prefetch
from jointvision.io.video import VideoFile, open_video
from jointvision.joint import JointModel, Status
from jointvision.pipeline.track import Tracker, track
from jointvision.sim.camera import SimulatedCapture
from jointvision.sim.instrument import look_at
from jointvision.sim.render import Imaging, render
from jointvision.sim.scenes import GEOMETRIES, sim_camera


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    cam = sim_camera()
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    return [render(cam, GEOMETRIES["y"], pose, a, Imaging(color=True), rng).image for a in (0.0, 5.0, 10.0, 15.0)]


@pytest.fixture(scope="module")
def videos(frames, tmp_path_factory):
    from jointvision.app.bench import write_video

    root = tmp_path_factory.mktemp("videos")
    return {c: write_video(root / f"v.{'avi' if c == 'mjpeg' else 'mp4'}", frames * 3, c, 30.0)
            for c in ("mjpeg", "h264")}


@pytest.mark.parametrize("codec,kind", [("mjpeg", MjpegVideo), ("h264", AvVideo)])
def test_fast_readers_give_what_opencv_gives(videos, codec, kind):
    src = open_video(videos[codec])
    assert isinstance(src, kind)
    ours = list(src)
    src.close()
    cap = cv2.VideoCapture(str(videos[codec]))
    ref = []
    while (got := cap.read())[0]:
        ref.append(cv2.cvtColor(got[1], cv2.COLOR_BGR2GRAY))
    assert len(ours) == len(ref) == 12
    for i, (a, b) in enumerate(zip(ours, ref, strict=True)):
        assert a.image.shape == (480, 640) and a.index == i
        assert a.t_s == pytest.approx(i / 30.0, abs=1e-6)
        # the same pixels up to the decoders' rounding (OpenCV goes through colour and back; the luma of
        # limited-range video is expanded to 0-255 as OpenCV's conversion does)
        # measured: 0.022 (MJPEG; 0.6 with an earlier OpenCV, whose JPEG decoder rounds differently), 1.52 (H.264)
        assert np.abs(a.image.astype(int) - b).mean() < {"mjpeg": 1.0, "h264": 2.0}[codec]
        assert np.isfinite(a.decode_ms)


def test_limited_range_luma_is_expanded_as_the_formula_says():
    """Every 8-bit value, in a strided view as PyAV's planes are: round((y - 16) 255 / 219), clipped to 0-255."""
    from jointvision.io.decode import expand_limited_range

    plane = np.zeros((3, 300), np.uint8)
    plane[:, :256] = np.arange(256, dtype=np.uint8)
    y = plane[:, :256]  # rows 300 bytes apart
    want = np.clip(np.floor((np.arange(256) - 16) * 255 / 219 + 0.5), 0, 255)
    got = expand_limited_range(y)
    assert got.dtype == np.uint8 and got.shape == (3, 256)
    np.testing.assert_array_equal(got, np.broadcast_to(want, (3, 256)))


def test_a_region_of_a_video_frame_and_then_the_rest_make_the_whole(videos):
    """An H.264 frame's luma taken only in a region, the rest zero; ``complete`` fills in the rest, to the image
    the whole frame gives."""
    src = open_video(videos["h264"])
    src.decode_box = (123, 45, 321, 234)
    boxed = list(src)
    src.close()
    src = open_video(videos["h264"])
    whole = [f.image for f in src]
    src.close()
    assert boxed[0].box is None and all(f.box == (123, 45, 321, 234) for f in boxed[1:])  # the first: peeked
    for f, want in zip(boxed[1:], whole[1:], strict=True):
        assert np.array_equal(f.image[45:234, 123:321], want[45:234, 123:321])
        assert not f.image[:45].any() and not f.image[234:].any() and not f.image[:, :123].any()
        assert f.complete() is f.image and f.box is None and np.array_equal(f.image, want)


@pytest.mark.parametrize("codec", ["mjpeg", "h264"])
def test_a_video_is_opened_and_decoded_once(videos, codec, monkeypatch):
    """The check that PyAV decodes the file reads its first frame, and tracking starts with that frame: the
    file is opened once and no frame is decoded twice."""
    from jointvision.io import decode, video

    opened, decoded = [], []
    open_container, decode_timed = video.open_container, decode._decode_timed
    monkeypatch.setattr(video, "open_container", lambda p: opened.append(p) or open_container(p))
    monkeypatch.setattr(decode, "_decode_timed", lambda *a: decoded.append(1) or decode_timed(*a))
    luma_region = decode.luma_region
    monkeypatch.setattr(decode, "luma_region", lambda *a: decoded.append(1) or luma_region(*a))
    src = open_video(videos[codec])
    frames = list(src)
    src.close()
    assert len(opened) == 1
    assert [f.index for f in frames] == list(range(12)) and all(f.image is not None for f in frames)
    assert len(decoded) == 12


def test_opencv_fallback_for_files_pyav_cannot_read(tmp_path):
    path = tmp_path / "x.avi"
    path.write_bytes(b"RIFF\x00\x00\x00\x00AVI " + b"\x00" * 400)
    with pytest.raises(Exception, match="cannot decode"):
        open_video(path)
    assert issubclass(VideoFile, object)


@pytest.mark.parametrize("partial", [False, True])
def test_corrupt_frames_and_a_size_change_are_flagged(frames, tmp_path, partial):
    """A raw MJPEG stream: frames of another size (same aspect: tracked on the scaled camera; other aspect:
    flagged) and a damaged frame (flagged); every frame gets a row, in order; also when the frames are
    decoded only down to the markers."""
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    jpeg = [cv2.imencode(".jpg", g)[1].tobytes() for g in gray]
    half = cv2.imencode(".jpg", cv2.resize(gray[1], (320, 240)))[1].tobytes()
    square = cv2.imencode(".jpg", gray[2][:, :480])[1].tobytes()
    damaged = jpeg[3][: len(jpeg[3]) // 2]
    path = tmp_path / "mixed.mjpeg"
    path.write_bytes(b"".join([jpeg[0], half, square, damaged, jpeg[0]]))
    src = open_video(path)
    src.workers = 1  # one frame decoded ahead: with the rows the frame before last asked for
    rows = [row for _, _, row in track(src, Tracker(JointModel(), sim_camera()), partial_decode=partial)]
    src.close()
    assert [r.frame for r in rows] == [0, 1, 2, 3, 4]
    assert rows[0].status != Status.BAD_FRAME and rows[4].status != Status.BAD_FRAME
    assert rows[1].status != Status.BAD_FRAME  # 320x240: the same camera at half the resolution
    assert rows[2].status == Status.BAD_FRAME and "aspect ratio" in rows[2].error
    assert rows[3].status == Status.BAD_FRAME and "corrupt" in rows[3].error


def test_mjpeg_decoded_on_several_threads_comes_in_order(tmp_path):
    """Frames decoded on a pool of threads come out in file order, a damaged one flagged in its place; the
    same frames as one thread gives."""
    rng = np.random.default_rng(0)
    levels = [20 * k + 30 for k in range(9)]
    jpeg = [cv2.imencode(".jpg", np.clip(v + rng.normal(0, 3, (48, 64)), 0, 255).astype(np.uint8))[1].tobytes()
            for v in levels]
    damaged = bytearray(jpeg[4])
    damaged[-40:-36] = b"\xff\xc9\x00\x01"  # a stray frame header inside the compressed data
    jpeg[4] = bytes(damaged)
    path = tmp_path / "levels.mjpeg"
    path.write_bytes(b"".join(jpeg))
    runs = {}
    for workers in (1, 3):
        src = open_video(path)
        assert isinstance(src, MjpegVideo)
        src.workers = workers
        runs[workers] = list(src)
        src.close()
    for a, b in zip(runs[1], runs[3], strict=True):
        assert a.index == b.index and a.error == b.error
        assert (a.image is None and b.image is None) or np.array_equal(a.image, b.image)
    frames = runs[3]
    assert [f.index for f in frames] == list(range(9)) and "corrupt" in frames[4].error
    means = [float(f.image.mean()) for f in frames if f.image is not None]
    assert np.allclose(means, levels[:4] + levels[5:], atol=1.2)  # each its own level (noise 3); measured 0.59


def _numbered(n, fail_at=None):
    for i in range(n):
        if i == fail_at:
            raise RuntimeError("the disk went away")
        yield Frame(np.zeros((2, 2), np.uint8), i / 30, i)


class _Iter:
    def __init__(self, gen):
        self.gen, self.closed = gen, False

    def __iter__(self):
        return self.gen

    def close(self):
        self.closed = True


def test_prefetch_keeps_every_frame_in_order_and_passes_errors_on():
    src = Prefetch(_Iter(_numbered(50)), depth=3)
    assert [f.index for f in src] == list(range(50))
    src = Prefetch(_Iter(_numbered(50, fail_at=7)))
    got = []
    with pytest.raises(RuntimeError, match="disk went away"):
        for f in src:
            got.append(f.index)
    assert got == list(range(7))
    src.close()
    assert src.source.closed


def test_prefetch_reads_while_the_consumer_works():
    """The reader goes on to the next frame while the consumer still works on the one it has: seen in the order
    of events (the consumer, holding frame i, waits for the reader to start on frame i + 1), not in timings."""
    reading = [threading.Event() for _ in range(11)]

    def slow():
        for i in range(10):
            reading[i].set()  # reading and decoding frame i starts
            yield Frame(None, 0.0, i)
        reading[10].set()

    overlapped = []
    got = []
    for f in Prefetch(_Iter(slow()), depth=2):
        # processing frame i: the reader has started on frame i + 1 meanwhile (the wait is only a timeout)
        overlapped.append(reading[f.index + 1].wait(10.0))
        got.append(f.index)
    assert got == list(range(10))
    assert all(overlapped) and len(overlapped) == 10
    # the reference: the same source read without Prefetch does not read ahead
    reading = [threading.Event() for _ in range(11)]
    assert [reading[f.index + 1].is_set() for f in _Iter(slow())] == [False] * 10


class _GatedCapture:
    """A camera whose every ``read()`` waits until the test lets one more frame come (``release``): the frames
    come when the test says, not on a clock. Frame k is ``frames[k % len(frames)]``; after ``n`` frames it
    fails, as an unplugged camera does. ``entered``: the reads begun; ``delivered``: the frames returned."""

    def __init__(self, frames, n, jpeg=False):
        self.frames = [cv2.imencode(".jpg", f)[1].reshape(-1) if jpeg else f for f in frames]
        self.n, self.entered, self.delivered = n, 0, 0
        self._gate = threading.Semaphore(0)
        self._cond = threading.Condition()

    def isOpened(self):  # noqa: N802
        return True

    def set(self, prop, value):
        return True

    def get(self, prop):
        return 0.0

    def release(self):
        pass

    def let(self, k, wait=True):
        """Let ``k`` more frames come and (``wait``) wait until the camera's reader has taken them all and begun
        the next read (so each has reached ``Latest``)."""
        target = self.delivered + k
        for _ in range(k):
            self._gate.release()
        if not wait:
            return
        with self._cond:
            assert self._cond.wait_for(lambda: self.entered > target, 10.0), "the reader did not come back"

    def read(self):
        with self._cond:
            self.entered += 1
            self._cond.notify_all()
        if not self._gate.acquire(timeout=10.0) or self.delivered >= self.n:
            return False, None
        frame = self.frames[self.delivered % len(self.frames)]
        self.delivered += 1
        return True, frame


def test_live_camera_gives_the_newest_frame_and_counts_the_rest(frames):
    """A consumer slower than the camera (three frames come while it works on one): it gets the newest frame
    each time, the two it had no time for dropped and counted; never a backlog."""
    cap = _GatedCapture(frames, n=16)
    src = Latest(CameraCapture(0, capture_factory=lambda i: cap, max_failures=1))
    cap.let(1, wait=False)  # the reader starts with the loop
    got = []
    for f in src:
        if f.image is None:
            break
        got.append((f.index, f.dropped))
        if cap.delivered < 16:
            cap.let(3)
        else:
            cap.let(1, wait=False)  # the last read: the camera stops
    src.close()
    assert got == [(0, 0)] + [(3 * k, 2) for k in range(1, 6)]  # the newest each time, two dropped
    assert sum(d for _, d in got) + len(got) == 16 and src.dropped_total == 10


def test_live_latency_of_a_fast_consumer(frames):
    """Processing faster than the camera: no frame dropped, each handed over as it comes (the consumer has
    frame k while the camera still waits to deliver frame k + 1), stamped on the camera's clock when read."""
    cap = _GatedCapture(frames, n=20)
    clock = iter(range(1000, 10_000))
    src = Latest(CameraCapture(0, capture_factory=lambda i: cap, max_failures=1, now=lambda: float(next(clock))))
    cap.let(1, wait=False)
    got = []
    for f in src:
        if f.image is None:
            break
        got.append((f.index, f.dropped, cap.delivered, f.arrival_s))
        cap.let(1, wait=cap.delivered < 20)
    src.close()
    assert [g[:3] for g in got] == [(k, 0, k + 1) for k in range(20)]
    assert [g[3] for g in got] == [1001.0 + k for k in range(20)]  # t0 read first, then one tick per read
    assert src.dropped_total == 0


def test_live_camera_decodes_only_the_frames_it_hands_on(frames, monkeypatch):
    """An MJPG camera and a slow consumer: the frames dropped are never decoded; a corrupt JPEG is flagged."""
    import jointvision.io.jpeg as jpeg

    decoded = []
    real = jpeg.decode_gray

    def counted(data):
        decoded.append(threading.current_thread().name)
        return real(data)

    monkeypatch.setattr(jpeg, "decode_gray", counted)
    cap = _GatedCapture(frames, n=31, jpeg=True)  # a consumer slower than the camera: 3 frames per step
    camera = CameraCapture(0, capture_factory=lambda i: cap, max_failures=1)
    cut = camera.decode(Frame(None, 0.0, 0, compressed=cap.frames[1][: len(cap.frames[1]) // 3]))
    assert cut.image is None and "corrupt frame from camera 0" in cut.error
    decoded.clear()
    src = Latest(camera)
    got = []
    cap.let(1, wait=False)
    for f in src:
        if f.image is None and "stopped delivering" in f.error:
            break
        got.append(f)
        if cap.delivered < 31:
            cap.let(3)
        else:
            cap.let(1, wait=False)
    src.close()
    assert [f.index for f in got] == list(range(0, 31, 3)) and [f.dropped for f in got] == [0] + [2] * 10
    assert len(decoded) == len(got)  # only the frames handed on
    assert "jointvision-camera" not in decoded  # on the consumer's thread, not the camera's
    assert all(f.compressed is None and f.image is not None and f.decode_ms > 0 for f in got)


class _Recorder(SimulatedCapture):
    pass


def test_camera_settings_asked_and_granted(frames):
    cap = _Recorder(frames, jpeg=True, stop_after=2)
    cam = CameraCapture(0, CameraSettings(resolution=(1920, 1080), fps=30.0, exposure=50.0, autofocus=False),
                        capture_factory=lambda i: cap, max_failures=1)
    p = cap.props
    assert p[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"MJPG")  # the default at 1080p
    assert (p[cv2.CAP_PROP_FRAME_WIDTH], p[cv2.CAP_PROP_FRAME_HEIGHT], p[cv2.CAP_PROP_FPS]) == (1920, 1080, 30.0)
    assert p[cv2.CAP_PROP_CONVERT_RGB] == 0 and p[cv2.CAP_PROP_EXPOSURE] == 50.0 and p[cv2.CAP_PROP_AUTOFOCUS] == 0
    assert cam.granted()["resolution"] == "1920x1080" and cam.granted()["fourcc"] == "MJPG"
    got = list(cam)
    assert got[0].image.shape == (480, 640) and got[0].image.dtype == np.uint8  # JPEG bytes decoded to grey
    assert got[-1].image is None and "stopped delivering" in got[-1].error
    with pytest.raises(Exception, match="--fourcc"):
        CameraSettings(fourcc="MJPEG")


def test_marker_that_leaves_the_search_region_is_found_in_the_same_frame():
    rng = np.random.default_rng(1)
    cam = sim_camera()
    near = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    moved = near.copy()
    moved[:3, 3] += (-25.0, -15.0, 0.0)  # the instrument jumps ~180 px in the image between two frames
    a = render(cam, GEOMETRIES["y"], near, 0.0, Imaging(), rng).image
    b = render(cam, GEOMETRIES["y"], moved, 0.0, Imaging(), rng).image
    tracker = Tracker(JointModel(), cam)
    assert tracker.process(a, 0.0).status != Status.MISSING_BOTH
    est = tracker.process(b, 1 / 30)
    assert {d.marker_id for d in est.detections} == {30, 42}


def test_markers_are_refined_where_their_motion_takes_them(monkeypatch):
    """A smooth sweep: the detector searches one frame in ``predict_frames + 1``; the others are refined from
    the last frame's corners moved at their velocity, as accurate as with a search every frame; a jerk the
    motion did not foresee is searched in the same frame."""
    from jointvision.markers.detect import DetectorSettings, MarkerDetector

    rng = np.random.default_rng(4)
    cam = sim_camera()
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    truth = 30.0 * np.sin(np.linspace(0.0, np.pi, 18))
    images = [render(cam, GEOMETRIES["y"], pose, float(a), Imaging(supersample=4), rng).image for a in truth]
    jerk = pose.copy()
    jerk[:3, 3] += (-2.0, -1.0, 0.0)  # about 15 px: far beyond the refinement's reach
    images.append(render(cam, GEOMETRIES["y"], jerk, float(truth[-1]), Imaging(supersample=4), rng).image)
    calls = []
    raw_detect = MarkerDetector._raw_detect
    monkeypatch.setattr(MarkerDetector, "_raw_detect", lambda *a, **k: calls.append(1) or raw_detect(*a, **k))
    runs = {}
    for predict in (4, 0):
        tracker = Tracker(JointModel(), cam, detector_settings=DetectorSettings(predict_frames=predict))
        angles, searched = [], []
        for i, img in enumerate(images):
            before = len(calls)
            angles.append(tracker.process(img, i / 30).angle_deg)
            if len(calls) > before:
                searched.append(i)
        runs[predict] = (np.array(angles[1:]), searched)
    angles, frames = runs[4]
    # measured: frames 0, 1 (the first motion, not known yet, moved the markers beyond the refinement's
    # reach), 6, 11, 16 and 18 (the jerk: the prediction's fit fails, the search finds them)
    assert frames[0] == 0 and 18 in frames and len(frames) <= 7
    assert max(np.diff(frames)) <= 5  # never more than predict_frames in a row without a search
    assert runs[0][1] == list(range(19))
    assert np.all(np.isfinite(angles))
    err = angles[:-1] - truth[1:]
    err0 = runs[0][0][:-1] - truth[1:]
    # measured: RMS 0.100 against 0.098 deg, no frame more than 0.07 deg apart
    assert np.sqrt(np.mean(err**2)) < 1.2 * np.sqrt(np.mean(err0**2))
    assert np.abs(angles - runs[0][0]).max() < 0.15  # the fits sample other pixels: noise apart


def test_track_csv_has_latency(videos, tmp_path, capsys):
    from jointvision.camera.io import write_opencv_yaml

    write_opencv_yaml(sim_camera(), tmp_path / "cam.yaml")
    out = tmp_path / "a.csv"
    code = main(["track", str(videos["mjpeg"]), "--camera", str(tmp_path / "cam.yaml"), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 12
    for r in rows:
        assert float(r["ready_time_s"]) >= float(r["capture_time_s"])
        assert float(r["latency_ms"]) == pytest.approx(
            (float(r["ready_time_s"]) - float(r["capture_time_s"])) * 1000, abs=0.01)
        assert r["dropped_frames"] == "0"


def test_threads_end_with_the_run(videos, tmp_path):
    before = threading.active_count()
    src = Prefetch(open_video(videos["mjpeg"]))
    for f in src:
        if f.index == 3:
            break
    src.close()
    time.sleep(0.2)
    assert threading.active_count() <= before


def test_bench_whose_mjpeg_writer_fails_stops_with_one_line(tmp_path, monkeypatch, capsys):
    import jointvision.app.bench as bm
    from jointvision.cli import main

    class Closed:
        def __init__(self, *a):
            pass

        def isOpened(self):  # noqa: N802 - the VideoWriter interface
            return False

    monkeypatch.setattr(bm.cv2, "VideoWriter", Closed)
    code = main(["bench", "--frames", "10", "--repeats", "1", "--resolutions", "480p", "--codecs", "mjpeg",
                 "--no-naive", "--no-live", "--out-dir", str(tmp_path / "b")])
    errs = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(errs) == 1 and errs[0].startswith("error: OpenCV's MJPEG writer cannot write")


def test_bench_writes_mjpeg_at_the_quality_asked(tmp_path):
    """`bench` on a short 640x480 sequence: the rows printed, and the MJPEG file at the JPEG quality asked (not
    the FFmpeg backend's fixed one: at quality 95 its frames about as large as libjpeg's)."""
    import av
    from typer.testing import CliRunner

    from jointvision.app.bench import render_sequence
    from jointvision.cli import app

    sizes = {}
    for q in (50, 95):
        out = tmp_path / f"q{q}"
        r = CliRunner().invoke(app, ["bench", "--frames", "10", "--repeats", "1", "--resolutions", "480p",
                                     "--codecs", "mjpeg", "--no-naive", "--no-live", "--jpeg-quality", str(q),
                                     "--out-dir", str(out)])
        assert r.exit_code == 0, r.output
        assert f"JPEG quality {q}" in r.output and "480p mjpeg" in r.output and "10/10" in r.output
        with av.open(str(out / "480p_mjpeg.avi")) as c:
            sizes[q] = np.mean([p.size for p in c.demux(c.streams.video[0]) if p.size])
    frame = render_sequence(640, 480, 1)[0][0]  # the sequence's first frame
    assert sizes[95] > 1.5 * sizes[50]  # measured 1.8x (OpenCV's MJPEG encoder has a quality scale of its own)
    ref = len(cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 95])[1])
    assert abs(sizes[95] / ref - 1) < 0.25  # as large as libjpeg's JPEG at quality 95: measured +11 %


def test_the_simulated_live_camera_moves_smoothly():
    """The bench's live camera loops without a jump: no frame-to-frame change beyond 2 deg, the loop's end
    included (by hand: amplitude A = 2 (n - 1) / pi deg, the fastest step between the two middle frames
    2 A sin(pi / (2 (n - 1))) = 1.98 deg for n = 8), and a live run delivers every frame of a second,
    processed or dropped."""
    from jointvision.app.bench import LIVE_FRAMES, live_latency, live_loop_angles_deg

    a = live_loop_angles_deg()
    assert a.size == 2 * LIVE_FRAMES - 2 and a[0] == pytest.approx(2.0 * (LIVE_FRAMES - 1) / np.pi)
    steps = np.abs(np.diff(np.append(a, a[0])))
    assert steps.max() <= 2.0 + 1e-12 and steps.max() > 1.9
    res = live_latency("480p", seconds=1.0)
    assert res.frames + res.dropped == 30 and res.frames > 0 and np.isfinite(res.latency_p95_ms)


@pytest.mark.parametrize("kind,mcu", [("colour", 16), ("grey", 8), ("444", 8), ("progressive", None)])
def test_the_top_rows_of_a_jpeg_decode_as_the_whole_does(frames, kind, mcu):
    """Only the rows asked for (rounded up to whole MCU rows) are decoded, to the pixels OpenCV's whole decode
    gives; the rest is zero. A progressive JPEG is decoded whole. A truncated JPEG is refused as a whole
    decode refuses it. A bytearray (patched where it is) decodes the same and is left as it was."""
    from jointvision.io.jpeg import decode_gray_top

    img = cv2.cvtColor(frames[1], cv2.COLOR_BGR2GRAY) if kind == "grey" else frames[1]
    params = {"444": [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444],
              "progressive": [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]}.get(kind, [])
    data = cv2.imencode(".jpg", img, params)[1].tobytes()
    whole = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    for rows in (1, 100, 237, 479, 480, 10_000):
        got, done = decode_gray_top(data, rows)
        assert got.shape == (480, 640) and got.dtype == np.uint8
        if mcu is None or rows >= 480 - mcu + 1:
            assert done is None and np.array_equal(got, whole)
            continue
        assert done == -(-rows // mcu) * mcu
        assert np.array_equal(got[:done], whole[:done]) and not got[done:].any()
        mutable = bytearray(data)
        again, done_again = decode_gray_top(mutable, rows)
        assert done_again == done and np.array_equal(again, got) and mutable == data
    with pytest.raises(ValueError):
        decode_gray_top(data[: len(data) // 3], 40)
    cut = bytearray(data[: len(data) // 3])
    with pytest.raises(ValueError):
        decode_gray_top(cut, 40)
    assert cut == data[: len(data) // 3]


@pytest.mark.parametrize("kind,mcu", [("colour", 16), ("grey", 8), ("444", 8), ("progressive", 16)])
def test_a_region_of_a_jpeg_decodes_as_the_whole_does(frames, kind, mcu):
    """Only the region asked for is decoded (its columns widened to whole MCUs at most), to the pixels OpenCV's
    whole decode gives; the rest is zero. A JPEG cut short is refused as a whole decode refuses it."""
    from jointvision.io import jpeg

    assert jpeg._decode_region is not None  # the C extension is built (setup.py)
    img = cv2.cvtColor(frames[1], cv2.COLOR_BGR2GRAY) if kind == "grey" else frames[1]
    params = {"444": [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444],
              "progressive": [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]}.get(kind, [])
    data = cv2.imencode(".jpg", img, params)[1].tobytes()
    whole = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    for box in [(0, 0, 640, 1), (0, 100, 640, 237), (203, 77, 411, 300), (1, 1, 2, 2), (600, 470, 700, 900),
                (-5, -5, 320, 200)]:
        got, done = jpeg.decode_gray_region(bytearray(data), box)
        assert got.shape == (480, 640) and got.dtype == np.uint8
        x0, y0, x1, y1 = done
        assert (y0, y1) == (max(box[1], 0), min(box[3], 480))
        assert max(box[0], 0) - mcu < x0 <= max(box[0], 0) and min(box[2], 640) <= x1 < min(box[2], 640) + mcu
        assert np.array_equal(got[y0:y1, x0:x1], whole[y0:y1, x0:x1])
        got[y0:y1, x0:x1] = 0
        assert not got.any()
    got, done = jpeg.decode_gray_region(data, (-1, 0, 641, 480))
    assert done is None and np.array_equal(got, whole)
    for cut in (data[: len(data) // 3], data[: len(data) - 2]):
        with pytest.raises(ValueError):
            jpeg.decode_gray_region(cut, (0, 0, 320, 40))
    with pytest.raises(ValueError):
        jpeg.decode_gray_region(b"\xff\xd8 not a jpeg", (0, 0, 10, 10))


def test_a_damaged_jpeg_region_is_refused_or_decoded_never_a_crash():
    """Bytes overwritten anywhere (header, tables, scan data) or the data cut short, for every kind of JPEG a
    camera sends (4:2:0, 4:2:2, 4:4:4, restart markers, progressive): the region decodes, at the image's size,
    or a ValueError says why; the C extension never reads or writes out of bounds (no crash)."""
    from jointvision.io.jpeg import decode_gray_region

    rng = np.random.default_rng(11)
    img = cv2.GaussianBlur((rng.random((120, 160, 3)) * 255).astype(np.uint8), (0, 0), 2)
    kinds = [[], [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422],
             [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444],
             [cv2.IMWRITE_JPEG_RST_INTERVAL, 4], [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]]
    clean = [cv2.imencode(".jpg", img, k)[1].tobytes() for k in kinds]
    outcomes = {"decoded": 0, "refused": 0}
    for i in range(600):
        data = bytearray(clean[i % len(clean)])
        for at in rng.integers(2, len(data), rng.integers(1, 5)):
            data[at] = rng.integers(0, 256)
        if i % 5 == 0:
            data = data[: rng.integers(2, len(data))]
        x0, y0 = int(rng.integers(-8, 170)), int(rng.integers(-8, 130))
        box = (x0, y0, x0 + int(rng.integers(0, 100)), y0 + int(rng.integers(0, 80)))
        try:
            got, _ = decode_gray_region(data, box)
        except ValueError:
            outcomes["refused"] += 1
            continue
        assert got.dtype == np.uint8 and got.ndim == 2
        outcomes["decoded"] += 1
    assert min(outcomes.values()) > 90  # both kinds exercised (measured: 419 decoded, 181 refused)


def _mjpeg_file(path, images):
    with path.open("wb") as f:
        for im in images:
            f.write(cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    return path


@pytest.mark.parametrize("codec", ["mjpeg", "h264"])
def test_tracking_decodes_only_the_region_the_markers_need(tmp_path, codec):
    """With ``partial_decode`` an MJPEG file's frames are decoded only around the tracked markers (with room
    for their motion), an H.264 file's luma taken only there, and give the same angles to the last digit as
    whole frames."""
    from jointvision.app.bench import write_video

    rng = np.random.default_rng(3)
    cam = sim_camera()
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    images = [render(cam, GEOMETRIES["y"], pose, float(a), Imaging(), rng).image for a in np.linspace(0, 20, 24)]
    path = (_mjpeg_file(tmp_path / "sweep.mjpeg", images) if codec == "mjpeg"
            else write_video(tmp_path / "sweep.mp4", [cv2.cvtColor(i, cv2.COLOR_GRAY2BGR) for i in images], "h264"))
    runs = {}
    for partial in (False, True):
        src = Prefetch(open_video(path))
        runs[partial] = [(f.box, f.image.shape, row.angle_deg, row.sigma_deg)
                         for f, _, row in track(src, Tracker(JointModel(), cam), partial_decode=partial)]
        src.close()
    assert all(r[0] is None for r in runs[False])
    cut = np.array([r[0] for r in runs[True] if r[0] is not None])
    # the markers lie in rows 130-280 and columns 190-420: with the refinement's reach and room for motion,
    # well inside the frame
    assert len(cut) >= 10 and all(r[1] == (480, 640) for r in runs[True])
    assert cut[:, 0].min() > 60 and cut[:, 1].min() > 20 and cut[:, 2].max() < 560 and cut[:, 3].max() < 420
    assert [r[2:] for r in runs[True]] == [r[2:] for r in runs[False]]
    assert all(r[2] is not None for r in runs[True])


@pytest.mark.parametrize("dx,dy", [(0, 150), (0, -120), (190, 0), (-170, 0)])
def test_a_marker_outside_the_decoded_region_is_found_in_the_same_frame(dx, dy):
    """The instrument jumps by 120-190 px between two frames, out of the region the tracker asked for: the
    frame is decoded whole then, and the markers are found in it as in the whole image."""
    from jointvision.io.jpeg import decode_gray, decode_gray_region

    rng = np.random.default_rng(4)
    cam = sim_camera()
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    a = render(cam, GEOMETRIES["y"], pose, 0.0, Imaging(), rng).image
    b = np.full_like(a, int(np.median(a)))
    h, w = a.shape
    b[max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] = a[max(-dy, 0):h - max(dy, 0), max(-dx, 0):w - max(dx, 0)]
    data = cv2.imencode(".jpg", b, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    whole = decode_gray(data)
    ref = Tracker(JointModel(), cam)
    ref.process(a, 0.0)
    want = {d.marker_id: d.corners_px for d in ref.process(whole, 1 / 30).detections}
    tracker = Tracker(JointModel(), cam)
    tracker.process(a, 0.0)
    box = tracker.box_needed(1)
    # the markers lie in rows 130-280 and columns 190-420
    assert box is not None and box[0] >= 100 and box[1] >= 60 and box[2] <= 520 and box[3] <= 360
    img, done = decode_gray_region(data, box)
    frame = Frame(img, 1 / 30, 1, box=done, jpeg=data)
    est = tracker.process(frame.image, frame.t_s, frame.box, frame.complete)
    assert frame.box is None and np.array_equal(frame.image, whole)  # decoded whole, once it was needed
    got = {d.marker_id: d.corners_px for d in est.detections}
    assert set(got) == set(want) == {30, 42}
    for i in want:
        assert np.array_equal(got[i], want[i])


def test_a_live_camera_decodes_the_region_asked_for(frames):
    """A camera's JPEG decoded only in the region the tracker asked for; ``complete`` gives the rest."""
    cap = SimulatedCapture(frames, fps=30.0, stop_after=2, jpeg=True)
    camera = CameraCapture(0, capture_factory=lambda i: cap, max_failures=1)
    camera.decode_box = (100, 50, 300, 200)
    frame = next(iter(camera))
    assert frame.box == (96, 50, 300, 200) and frame.image.shape == (480, 640)  # from a whole 16 px MCU
    whole = cv2.imdecode(np.frombuffer(cap.frames[0], np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(frame.image[50:200, 96:300], whole[50:200, 96:300])
    frame.image[50:200, 96:300] = 0
    assert not frame.image.any()
    assert np.array_equal(frame.complete(), whole) and frame.box is None
    camera.close()


def test_the_region_asked_for_allows_for_the_frames_decoded_ahead(frames, videos):
    """A file's decoders work ``DECODE_LEAD_FRAMES`` ahead of tracking: its region allows for that much motion;
    a live camera's frame is decoded when it is taken, the next one after the frame tracked."""
    from jointvision.pipeline import track as pipeline

    cam = sim_camera()
    leads = {}
    for name, source in (("file", Prefetch(open_video(videos["mjpeg"]))),
                         ("camera", Latest(CameraCapture(0, capture_factory=lambda i: SimulatedCapture(
                             frames, fps=30.0, stop_after=6, jpeg=True), max_failures=1)))):
        tracker = Tracker(JointModel(), cam)
        asked = []
        real = tracker.box_needed
        tracker.box_needed = lambda lead, real=real, asked=asked: asked.append(lead) or real(lead)
        boxes = [f.box for f, _, _ in track(source, tracker, partial_decode=True)]
        source.close()
        leads[name] = set(asked)
        assert len(boxes) >= 5 and any(b is not None for b in boxes)
    assert leads == {"file": {pipeline.DECODE_LEAD_FRAMES}, "camera": {1}}


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="per-thread priority: Linux")
def test_jpeg_decoders_run_below_the_tracking(videos, monkeypatch):
    """The decoders work ahead of tracking on threads of lower priority: tracking gets a core when it wants one."""
    import os

    from jointvision.io import decode

    nice = []
    real = decode._decode_timed

    def noted(*a):
        nice.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return real(*a)

    monkeypatch.setattr(decode, "_decode_timed", noted)
    src = open_video(videos["mjpeg"])
    src.workers = 2
    assert len(list(src)) == 12
    src.close()
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    # the first frame is decoded where the file is opened, the others on the pool
    assert nice[0] == mine and set(nice[1:]) == {min(mine + decode.DECODER_NICE, 19)}


def test_a_frame_decoded_again_in_full_makes_the_next_ones_whole(tmp_path):
    """The instrument drops 150 px below the region decoded: that frame is decoded again in full and the next
    ``PARTIAL_BACKOFF_FRAMES`` ones are decoded whole; every frame is measured, as from whole frames."""
    from jointvision.pipeline import track as pipeline

    rng = np.random.default_rng(5)
    cam = sim_camera()
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    up = [render(cam, GEOMETRIES["y"], pose, float(a), Imaging(), rng).image for a in np.linspace(0, 5, 6)]
    down = []
    for img in up:
        shifted = np.zeros_like(img)
        shifted[150:] = img[:-150]
        down.append(shifted)
    path = _mjpeg_file(tmp_path / "drop.mjpeg", up + down + up[:2])
    runs = {}
    for partial in (False, True):
        src = open_video(path)
        src.workers = 1  # one frame decoded ahead: with the region the frame before last asked for
        runs[partial] = [(f.box, row.angle_deg) for f, _, row in
                         track(src, Tracker(JointModel(), cam), partial_decode=partial)]
        src.close()
    boxes = [b for b, _ in runs[True]]
    assert all(b is not None for b in boxes[2:6])  # tracked: a region only
    # frames 6 and 7 (decoded before 6 was processed) were decoded again in full, the rest whole
    assert all(b is None for b in boxes[6:]) and 6 + 1 + 1 < pipeline.PARTIAL_BACKOFF_FRAMES
    assert [a for _, a in runs[True]] == [a for _, a in runs[False]]
    assert all(a is not None for _, a in runs[True])
