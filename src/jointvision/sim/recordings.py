"""Simulated recordings as a lab keeps them: short videos (MJPEG) or folders of images, with the camera file, for
batch processing and its tests and benchmark."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..camera.io import write_opencv_yaml
from .motion import Motion
from .render import Imaging
from .scenes import SCENES, SceneSpec, sequence, sim_camera


def small_scene(width: int = 320, height: int = 240, supersample: int = 2) -> SceneSpec:
    """The near scene at another resolution, the camera brought closer so that the markers keep about 55 px."""
    near = SCENES["near"]
    k = width / near.width
    return replace(near, name=f"near-{width}x{height}", width=width, height=height,
                   distance_mm=(near.distance_mm[0] * k, near.distance_mm[1] * k),
                   imaging=Imaging(blur_px=0.6, noise_sigma=2.0, supersample=supersample))


def render_motion(frames: int, seed: int = 0, scene: SceneSpec | None = None, axis: str = "y",
                  fps: float = 30.0, amplitude_deg: float = 40.0) -> list[np.ndarray]:
    """``frames`` grey images of a smooth motion seen by a fixed camera (a different view per ``seed``)."""
    scene = scene or small_scene()
    motion = Motion(kind="smooth", fps=fps, duration_s=frames / fps, amplitude_deg=amplitude_deg,
                    period_s=max(2 * frames / fps, 0.1))
    az = 30.0 + 40.0 * (seed % 5)
    return [f.image for _, f in sequence(motion, axis, scene, seed, azimuth_deg=az)][:frames]


def write_video(path: Path, images: list[np.ndarray], fps: float = 30.0) -> Path:
    """An MJPEG video (AVI) of grey ``images``."""
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img)
    writer.release()
    return path


def write_images(folder: Path, images: list[np.ndarray]) -> Path:
    """A folder of PNG images (img0.png, img1.png, ...)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"img{i}.png"), img)
    return folder


def write_camera(path: Path, scene: SceneSpec | None = None) -> Path:
    """The simulated camera's file (OpenCV YAML) for ``scene``'s resolution."""
    scene = scene or small_scene()
    write_opencv_yaml(sim_camera(scene.width, scene.height), path)
    return path
