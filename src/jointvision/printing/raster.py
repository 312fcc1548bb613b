"""PNG files of rendered drawings, with their dpi (the drawings are rendered by ``layout.render_drawing``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import ConfigError


def write_png(path: str | Path, img: np.ndarray, dpi: float) -> None:
    """A grey image as PNG with its resolution (pHYs), written by Pillow."""
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 2:
        raise ConfigError(f"expected a 2-D uint8 grey image, got {a.dtype} {a.shape}")
    Image.fromarray(a, mode="L").save(str(path), format="PNG", dpi=(float(dpi), float(dpi)))
