"""'demo': the main job on the simulated instrument, from the zero to a plot of measured against true angle."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..files import atomic_write, claim_folder
from ..io.sinks import TrackRow
from ..joint.model import JointModel, save_joint
from ..pipeline.setup import JointCalibration, calibrate_joint
from ..pipeline.track import Tracker
from ..sim.motion import Motion
from ..sim.source import SimSource
from ..validation.report import plot_tracking
from .inputs import sim_axis
from .track import run_track

DEMO_STAMP = ".jointvision-demo"


@dataclass
class DemoResult:
    joint_path: Path
    csv_path: Path
    plot_path: Path
    calibration: JointCalibration
    rows: list[TrackRow]


def demo(
    out_dir: Path, axis: str = "y", duration_s: float = 4.0, scene: str = "near", seed: int = 0,
    on_row: Callable[[TrackRow, int], None] | None = None,
) -> DemoResult:
    """The main job on the simulated instrument: zero with the joint locked at 0 deg, the hinge from a sweep
    (kept only where the pin model fits), a smooth motion tracked with each marker hidden for a moment, the
    CSV and a plot of measured against true angle. ``out_dir`` is the demo's own folder (it may be reused).
    ``on_row(row, frames)`` hears of every tracked row and the number of frames to track."""

    model, _ = JointModel().with_overrides(axis=axis)
    ax = sim_axis(model)
    claim_folder(out_dir, DEMO_STAMP, ["joint.toml", "angles.csv", "angles.png"])
    zsrc = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15), ax, scene, seed)
    hsrc = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2), ax, scene,
                     seed + 2)
    cal = calibrate_joint(model, zsrc.camera, zsrc, hsrc)
    joint_path = out_dir / "joint.toml"
    save_joint(cal.model, joint_path)
    # the proximal marker is hidden for 0.5 s (its last pose is held), then the distal marker for 0.3 s (no
    # angle: those rows are flagged)
    t_hide = duration_s * 0.4
    hide = {model.proximal_id: (t_hide, t_hide + 0.5), model.distal_id: (t_hide + 1.0, t_hide + 1.3)}
    src = SimSource(Motion(kind="smooth", duration_s=duration_s), ax, scene, seed + 1, hide)
    csv_path = out_dir / "angles.csv"
    total = len(src)
    seen = None if on_row is None else (lambda row: on_row(row, total))
    rows = run_track(src, Tracker(cal.model, src.camera), csv_path, ["true_angle_deg"], seen)
    plot_path = out_dir / "angles.png"
    atomic_write(plot_path, lambda p: plot_tracking(rows, p, title=f"simulated instrument, axis {axis}, "
                                                                  f"scene {scene}"))
    return DemoResult(joint_path, csv_path, plot_path, cal, rows)
