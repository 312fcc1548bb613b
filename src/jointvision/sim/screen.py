"""A simulated camera filming a flashing screen, with a known latency: the truth ``jointvision latency sim`` is
measured against.

The screen (``FlashingScreen``) is dark, then turns bright and dark at the flip times it is given, each shown
``display_latency_s`` after it was reported (a real screen's refresh and input lag). The camera
(``ScreenCamera``) takes a frame every ``1 / fps`` s; its rows are exposed one after another (a rolling
shutter: row r's exposure is centred ``(r / (rows - 1) - 0.5) * readout_s`` from the frame's mid-exposure), each
for ``exposure_s``, and a frame reaches the host ``latency_s`` after its middle row's mid-exposure, give or take
a random ``jitter_s / 2`` (USB and driver). All on one simulated clock: nothing waits.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from ..camera.latency import Flip
from ..io.frame import Frame


class FlashingScreen:
    """A screen dark until ``flips_t_s[0]``, then bright and dark in turn at each flip time (s, simulated host
    clock), the light following each flip by ``display_latency_s``."""

    def __init__(self, flips_t_s: Sequence[float], dark: float = 30.0, bright: float = 200.0,
                 display_latency_s: float = 0.0) -> None:
        self.flips_t_s = np.asarray(sorted(flips_t_s), dtype=np.float64)
        self.dark, self.bright = float(dark), float(bright)
        self.display_latency_s = float(display_latency_s)

    @property
    def flips(self) -> list[Flip]:
        """The flips as the screen reports them (bright first)."""
        return [Flip(float(t), k % 2 == 0) for k, t in enumerate(self.flips_t_s)]

    def bright_fraction(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """The share of each interval [t0, t1] (arrays, s) during which the screen was lit."""
        edges = self.flips_t_s + self.display_latency_s
        # the time lit up to t: the sum over the bright intervals [edges[2i], edges[2i+1]] of their part before t
        def lit_until(t: np.ndarray) -> np.ndarray:
            on, off = edges[0::2], np.append(edges[1::2], np.inf)[: len(edges[0::2])]
            return np.clip(t[..., None] - on, 0.0, off - on).sum(axis=-1)

        span = np.maximum(t1 - t0, 1e-12)
        return (lit_until(t1) - lit_until(t0)) / span


class ScreenCamera:
    """Frames of ``screen`` from ``start_s`` to ``start_s + duration_s`` (see the module's text), ``size``
    (width, height) px, grey 8-bit with Gaussian noise of ``noise`` grey levels."""

    def __init__(self, screen: FlashingScreen, duration_s: float, fps: float = 30.0, latency_s: float = 0.08,
                 exposure_s: float | None = None, readout_s: float | None = None, jitter_s: float = 0.002,
                 noise: float = 2.0, size: tuple[int, int] = (64, 48), start_s: float = 0.0, seed: int = 0) -> None:
        self.screen = screen
        self.fps, self.latency_s, self.jitter_s = float(fps), float(latency_s), float(jitter_s)
        self.exposure_s = 0.5 / fps if exposure_s is None else float(exposure_s)
        self.readout_s = 0.5 / fps if readout_s is None else float(readout_s)
        self.noise, self.size, self.start_s = float(noise), size, float(start_s)
        self.count = int(duration_s * fps)
        self.seed = seed

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Iterator[Frame]:
        rng = np.random.default_rng(self.seed)
        w, h = self.size
        rows = (np.arange(h) / max(h - 1, 1) - 0.5) * self.readout_s
        phase = rng.uniform(0, 1 / self.fps)
        for i in range(self.count):
            mid = self.start_s + phase + i / self.fps
            centres = mid + rows
            lit = self.screen.bright_fraction(centres - self.exposure_s / 2, centres + self.exposure_s / 2)
            level = self.screen.dark + (self.screen.bright - self.screen.dark) * lit
            img = level[:, None] + rng.normal(0.0, self.noise, (h, w))
            stamp = mid + self.latency_s + rng.uniform(-self.jitter_s / 2, self.jitter_s / 2)
            yield Frame(np.clip(img, 0, 255).astype(np.uint8), stamp, i, "", arrival_s=stamp)

    def close(self) -> None:
        pass
