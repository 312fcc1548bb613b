"""Frame sources: SOURCE opened as a camera index, a video file, an image folder or a glob.

Every source is an iterable of ``Frame`` with ``len()`` when the count is known (for progress bars) and
``close()``. Unreadable single images become frames with ``image=None`` and an ``error`` (the row is
flagged, the run goes on); a source that cannot be opened at all raises ``SourceError``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import SourceError

if TYPE_CHECKING:
    pass
from .capture import MAX_CAMERA_INDEX, CameraCapture, CameraSettings
from .frame import FrameSource, check_fps
from .images import IMAGE_SUFFIXES, ImageFiles
from .video import open_video


def open_source(spec: str, fps: float | None = None, camera: CameraSettings | None = None,
                latency_s: float = 0.0) -> FrameSource:
    """Open SOURCE: an integer camera index, a video file, a folder of images or a glob (the simulated
    instrument, ``sim``, is opened by ``jointvision.sim.source``).

    ``fps`` is the frame rate of an image sequence (its time stamps), or the rate asked of a camera; video
    files are read by the fastest reader for their codec (``io.decode.open_video``). ``latency_s``: a camera's
    measured latency, carried by its frames (``Frame.latency_s``)."""

    s = str(spec).strip()
    fps = check_fps(fps)
    if s.lower() == "sim":
        raise SourceError("the simulated instrument 'sim' is opened by jointvision.sim.source, not by open_source")
    if s.isascii() and s.isdigit():
        index = int(s)
        if index > MAX_CAMERA_INDEX:
            raise SourceError(f"camera index {s} is out of range (0..{MAX_CAMERA_INDEX})")
        settings = camera or CameraSettings()
        if fps is not None and settings.fps is None:
            settings = CameraSettings(settings.resolution, fps, settings.fourcc, settings.exposure,
                                      settings.autofocus)
        return CameraCapture(index, settings, latency_s=latency_s)
    p = Path(s)
    if p.is_dir():
        return ImageFiles.from_spec(s, fps)
    if p.is_file():
        if p.suffix.lower() in IMAGE_SUFFIXES:
            return ImageFiles([p], fps)
        return open_video(p)  # type: ignore[return-value]
    if any(ch in s for ch in "*?["):
        return ImageFiles.from_spec(s, fps)
    raise SourceError(missing_source_message(s))


def missing_source_message(spec: str) -> str:
    return (f"source {spec}: no such file or folder (SOURCE is a camera index, a video file, an image folder, a "
            "glob or 'sim')")


def check_source_found(spec: str) -> None:
    """SourceError when SOURCE names a file or folder that does not exist (checked before anything else is
    asked for, so that a mistyped video is named as the problem)."""
    s = str(spec).strip()
    if s.lower() == "sim" or (s.isascii() and s.isdigit()) or any(ch in s for ch in "*?["):
        return
    if not Path(s).exists():
        raise SourceError(missing_source_message(s))


