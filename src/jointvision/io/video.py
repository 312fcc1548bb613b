"""Video files: the fastest reader for a file's codec (``open_video``), OpenCV's VideoCapture as the fallback."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import cv2

from ..errors import SourceError

if TYPE_CHECKING:
    pass
from .decode import AvSource, AvVideo, MjpegVideo, open_container
from .frame import Frame
from .images import to_gray8


class VideoFile:
    """A video file, frames in order, time stamps from the container (or frame index / fps)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SourceError(f"video file {self.path} does not exist")
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)  # (the built-in AVI reader prints to stderr)
        ok, first = self._cap.read() if self._cap.isOpened() else (False, None)
        if not ok or first is None:
            self._cap.release()
            raise SourceError(f"{self.path}: cannot decode this video (corrupt or unsupported format)")
        self._first = first
        self.fps = self._cap.get(cv2.CAP_PROP_FPS) or 0.0
        self._count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)

    def __len__(self) -> int:
        return max(self._count, 0)

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        img = self._first
        while img is not None:
            pos_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
            t = i / self.fps if self.fps > 0 else (pos_ms / 1000.0 if pos_ms else float(i))
            yield Frame(to_gray8(img), t, i, "")
            i += 1
            ok, img = self._cap.read()
            if not ok:
                img = None
        if self._count and i < self._count - 1:
            yield Frame(None, i / self.fps if self.fps else float(i), i, "",
                        error=f"video ended early at frame {i} of {self._count} (truncated or corrupt)")

    def close(self) -> None:
        self._cap.release()


def open_video(path: str | Path) -> object:
    """The fastest reader for a video file: MJPEG through PyAV and libjpeg-turbo, other codecs through PyAV,
    anything else through OpenCV's VideoCapture."""

    p = Path(path)
    if not p.is_file():
        raise SourceError(f"video file {p} does not exist")
    container = open_container(p)
    if container is None:
        return VideoFile(p)
    codec = container.streams.video[0].codec_context.name  # type: ignore[attr-defined]
    source: AvSource = MjpegVideo(p, container) if codec == "mjpeg" else AvVideo(p, container)
    first = source.peek()
    if first is None or first.image is None:  # PyAV opens it but cannot decode it: let OpenCV try
        source.close()
        return VideoFile(p)
    return source
