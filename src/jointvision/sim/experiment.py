"""Simulated validation experiments with known truth: a tendon joint whose real geometry differs from the
derived model, the vision pipeline on rendered frames, a simulated EM sensor and lines drawn on images.

Writes the same files a lab records, so that ``jointvision analyze`` can be run on them:
``protocol.csv`` (discretized), ``vision.csv`` (from the tracker), ``em.csv`` (EM log), ``tendon.toml``
(the derived model), ``svg/step_NNN.svg``, and ``truth.csv`` (the true angles, for checking).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import axis_angle_matrix, matrix_to_quaternion, rotvec_to_matrix
from ..io.frame import Frame
from ..io.sinks import CsvSink
from ..joint.model import JointModel
from ..lab.protocols import discretized_protocol
from ..pipeline.setup import calibrate_joint
from ..pipeline.track import Tracker, track
from ..tendon.model import Command, Servo, TendonGeometry, TendonJoint, save_tendon_joint
from ..validation.em import ToolTrack, write_em_log
from .instrument import look_at
from .render import render
from .scenes import SCENES, instrument, sim_camera

#: the model as designed, and the joint as built (longer proximal edge, wider tube, a stretchier tendon)
DESIGNED = TendonJoint(TendonGeometry(2.5, 2.5, 6.0), Servo(5.0, 90.0), Servo(5.0, 90.0), theta_max_deg=60.0)
AS_BUILT = TendonJoint(TendonGeometry(2.8, 2.4, 6.4), Servo(4.6, 90.0), Servo(4.75, 90.0))

#: NDI Aurora 6-DOF orientation accuracy, RMS (deg), for the relative rotation of the two sensors
EM_RMS_DEG = 0.30
EM_FPS = 40.0

PROTOCOL_COLUMNS = ["step", "target_deg", "motor", "direction", "servo1_deg", "servo2_deg", "dl1_mm", "dl2_mm",
                    "dl_mm", "t_start_s", "t_end_s", "svg"]


@dataclass(frozen=True)
class Step:
    """One held angle of the protocol: the command that reached it, its hold and the angle really reached."""

    step: int
    command: Command
    dl_mm: float  # the pulling motor's tendon change r (servo - taut), mm
    t_start_s: float
    t_end_s: float
    svg: str
    true_deg: float


def _plant_angle(motor: int, direction: str, servo1: float, servo2: float) -> float:
    """The as-built joint's angle under the commands: the pulling motor's tendon sets it."""
    return AS_BUILT.angle_deg(motor, servo1 if motor == 1 else servo2, direction)


def _em_noise(rng: np.random.Generator, n: int, rms_deg: float = EM_RMS_DEG) -> np.ndarray:
    """Per-sensor rotation errors; the relative rotation of two sensors then has ``rms_deg`` RMS."""
    return rng.normal(0.0, math.radians(rms_deg) / math.sqrt(6.0), (n, 3))


def em_tracks(angles_deg: np.ndarray, rng: np.random.Generator, axis: np.ndarray,
              rms_deg: float = EM_RMS_DEG) -> dict[str, ToolTrack]:
    """Two sensors glued in arbitrary orientations on the links; the distal one turns by ``angles_deg`` about
    the hinge ``axis``; the relative rotation has ``rms_deg`` RMS error."""
    base = rotvec_to_matrix(rng.normal(0, 1, 3))
    prox_mount = rotvec_to_matrix(rng.normal(0, 0.5, 3))  # sensor frame in the proximal marker frame
    dist_mount = rotvec_to_matrix(rng.normal(0, 0.5, 3))
    n = angles_deg.size
    tracks = {k: ToolTrack(k, np.zeros((n, 4)), np.zeros((n, 3)), np.full(n, 0.1)) for k in ("1", "2")}
    np_, nd = _em_noise(rng, n, rms_deg), _em_noise(rng, n, rms_deg)
    for k, a in enumerate(angles_deg):
        Rp = base @ prox_mount @ rotvec_to_matrix(np_[k])
        Rd = base @ axis_angle_matrix(axis, math.radians(a)) @ dist_mount @ rotvec_to_matrix(nd[k])
        tracks["1"].quaternion[k] = matrix_to_quaternion(Rp)
        tracks["2"].quaternion[k] = matrix_to_quaternion(Rd)
        tracks["2"].position_mm[k] = [16.0, 0.0, 0.0]
    return tracks


def _svg(path: Path, angle_deg: float, rng: np.random.Generator, human_sd_deg: float = 0.7) -> None:
    """Lines drawn along the two links on a side view, as a person does in Inkscape (relative paths)."""
    a = math.radians(angle_deg + rng.normal(0.0, human_sd_deg))
    x0, y0, n = 40.0, 100.0, 60.0
    # counter-clockwise on the image for positive angles: y goes up the page
    path.write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" width="200mm" height="200mm" viewBox="0 0 200 200">\n'
        f'<g transform="translate(0.5,0.5)"><path d="m {x0 - n:.3f},{y0:.3f} {n:.3f},0" />\n'
        f'<path d="M {x0:.3f},{y0:.3f} l {n * math.cos(a):.4f},{-n * math.sin(a):.4f}" /></g>\n</svg>\n',
        encoding="utf-8",
    )


def _vision(frames: list[tuple[float, float]], axis: str, scene: str, rng: np.random.Generator,
            out_csv: Path, zero_frames: int = 10, on_progress: Callable[[int, int], None] | None = None) -> None:
    """Render (t_s, true angle) frames, zero the tracker on frames locked at 0 deg, track, write the CSV;
    ``on_progress(frames done, frames in all)`` after every frame."""
    spec = SCENES[scene]
    cam = sim_camera(spec.width, spec.height)
    geom = instrument(axis)
    cam_T_prox = look_at(float(np.mean(spec.distance_mm)), 22.0, 30.0, 0.0, (geom.spacing_mm / 2, 0.0, 0.0))
    model = JointModel(axis=tuple(geom.hinge_axis))
    zero = [Frame(render(cam, geom, cam_T_prox, 0.0, spec.imaging, rng).image, i / 30, i) for i in range(zero_frames)]
    model = calibrate_joint(model, cam, zero).model
    # rendered one at a time, in the order (and with the random numbers) of rendering them all first
    source = (Frame(render(cam, geom, cam_T_prox, a, spec.imaging, rng).image, t, i)
              for i, (t, a) in enumerate(frames))
    sink = CsvSink(out_csv)
    try:
        for k, (_, _, row) in enumerate(track(source, Tracker(model, cam))):
            sink.write(row)
            if on_progress is not None:
                on_progress(k + 1, len(frames))
    finally:
        sink.close()


def simulate_discrete(out_dir: str | Path, seed: int = 0, step_deg: float = 5.0, readings: int = 15,
                      hold_s: float = 1.0, axis: str = "y", scene: str = "near",
                      on_progress: Callable[[int, int], None] | None = None) -> list[Step]:
    """The discretized-angle experiment of the reference work; returns the steps with their true angles.
    ``on_progress(frames done, frames in all)`` after every vision frame."""
    out = Path(out_dir)
    (out / "svg").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    steps: list[Step] = []
    t = 0.0
    s1, s2 = DESIGNED.servo_deg(0.0)
    steps.append(Step(0, Command(0.0, 0, "zero", s1, s2, 0.0, 0.0), 0.0, t, t + hold_s, "svg/step_000.svg", 0.0))
    for k, cmd in enumerate(DESIGNED.command_sequence(discretized_protocol(step_deg)), start=1):
        t += hold_s
        dl = cmd.dl1_mm if cmd.motor == 1 else cmd.dl2_mm
        true = _plant_angle(cmd.motor, cmd.direction, cmd.servo1_deg, cmd.servo2_deg)
        steps.append(Step(k, cmd, dl, t, t + hold_s, f"svg/step_{k:03d}.svg", true))
    with (out / "protocol.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(PROTOCOL_COLUMNS)
        for s in steps:
            c = s.command
            w.writerow([s.step, f"{c.target_deg:g}", c.motor, c.direction, f"{c.servo1_deg:.4f}",
                        f"{c.servo2_deg:.4f}", f"{c.dl1_mm:.5f}", f"{c.dl2_mm:.5f}", f"{s.dl_mm:.5f}",
                        f"{s.t_start_s:.3f}", f"{s.t_end_s:.3f}", s.svg])
            _svg(out / s.svg, s.true_deg, rng)
    save_tendon_joint(DESIGNED, out / "tendon.toml")
    # vision: `readings` frames inside each hold; EM: 40 fps over the whole run
    frames = [(s.t_start_s + (j + 0.5) * hold_s / readings, s.true_deg) for s in steps for j in range(readings)]
    _vision(frames, axis, scene, rng, out / "vision.csv", on_progress=on_progress)
    t_em = np.arange(0.0, steps[-1].t_end_s, 1.0 / EM_FPS)
    idx = np.clip(np.searchsorted([s.t_start_s for s in steps], t_em, side="right") - 1, 0, len(steps) - 1)
    em_true = np.array([steps[i].true_deg for i in idx])
    write_em_log(out / "em.csv", t_em, em_tracks(em_true, rng, np.asarray(instrument(axis).hinge_axis)))
    with (out / "truth.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "target_deg", "true_deg"])
        for s in steps:
            w.writerow([s.step, f"{s.command.target_deg:g}", f"{s.true_deg:.6f}"])
    return steps


def simulate_continuous(out_dir: str | Path, seed: int = 0, duration_s: float = 8.0, em_delay_s: float = 0.1,
                        axis: str = "y", scene: str = "near", fps_range: tuple[float, float] = (4.0, 30.0),
                        hold_s: float = 1.0, on_progress: Callable[[int, int], None] | None = None
                        ) -> dict[str, float]:
    """Continuous motion: vision at a varying 4-30 fps with per-frame time stamps, EM at 40 fps showing the
    same motion ``em_delay_s`` later. Both start with ``hold_s`` at 0 deg (for the EM zero).
    ``on_progress(frames done, frames in all)`` after every vision frame."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)

    def angle(t: np.ndarray) -> np.ndarray:
        m = np.clip(np.asarray(t) - hold_s, 0.0, None)
        return 35.0 * np.sin(2 * np.pi * m / 4.0) + 6.0 * np.sin(2 * np.pi * m / 1.1)

    tv = [0.0]
    while tv[-1] < duration_s:
        tv.append(tv[-1] + 1.0 / rng.uniform(*fps_range))
    tv_arr = np.array(tv[:-1])
    _vision([(float(t), float(angle(t))) for t in tv_arr], axis, scene, rng, out / "vision.csv",
            on_progress=on_progress)
    t_em = np.arange(0.0, duration_s, 1.0 / EM_FPS)
    write_em_log(out / "em.csv", t_em, em_tracks(angle(t_em - em_delay_s), rng,
                                                   np.asarray(instrument(axis).hinge_axis)))
    return {"em_delay_s": em_delay_s, "vision_frames": float(tv_arr.size), "hold_s": hold_s}


