"""Hard scenes: the simulated instrument under occlusion, the plasma plume, glare and motion blur, tracked by
the real tracker, with every frame scored against the truth.

A frame is *measured* when its row has an angle, *flagged* when its status is not ``ok`` or its
``edge_quality`` names a weak marker, and *wrong but unflagged* when it is ``ok``, unflagged and its error
exceeds both ``WRONG_SIGMAS`` times its ``sigma_deg`` and ``WRONG_MIN_DEG``: a wrong angle given silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..joint.model import JointModel
from ..joint.status import Status
from ..markers.detect import QUALITY_OK
from ..pipeline.track import Tracker, track
from .instrument import prox_T_dist
from .motion import Motion
from .scenes import SCENES, instrument, with_imaging
from .source import SimSource

#: a frame with an angle is wrong when its error exceeds this many of its sigma_deg ...
WRONG_SIGMAS = 4.0
#: ... and this many degrees
WRONG_MIN_DEG = 0.5


@dataclass(frozen=True)
class HardCondition:
    """One hard scene: changes to the scene's ``Imaging`` and the camera's drift (mm/s)."""

    name: str
    imaging: dict = field(default_factory=dict)
    pan_mm_s: tuple[float, float] = (0.0, 0.0)
    description: str = ""


PROXIMAL_ID, DISTAL_ID = 30, 42

CONDITIONS = {
    c.name: c
    for c in (
        HardCondition("clean", {}, description="the scene as it is"),
        HardCondition("smear light", {"smear_marker": DISTAL_ID, "smear_width_mm": 2.0, "smear_opacity": 0.3},
                      description="a 2 mm band of opacity 0.3 across the distal marker"),
        HardCondition("smear", {"smear_marker": DISTAL_ID, "smear_width_mm": 2.0, "smear_opacity": 0.5},
                      description="a 2 mm band of opacity 0.5 across the distal marker"),
        HardCondition("smear edge", {"smear_marker": DISTAL_ID, "smear_width_mm": 1.5, "smear_opacity": 0.8,
                                     "smear_angle_deg": 90.0, "smear_offset_mm": -4.5},
                      description="a 1.5 mm band of opacity 0.8 along the distal marker's right edge"),
        HardCondition("smear opaque", {"smear_marker": DISTAL_ID, "smear_width_mm": 4.0, "smear_opacity": 1.0},
                      description="a 4 mm opaque band across the distal marker"),
        HardCondition("leaving view", {}, pan_mm_s=(-60.0, 0.0),
                      description="the camera drifting 60 mm/s: the distal marker, then the proximal one, leave"),
        HardCondition("plume", {"plume_level": 500.0, "plume_radius_mm": 6.0, "plume_flicker": 0.4,
                                "plume_offset_mm": (0.0, 0.0, 0.0)},
                      description="a glow of 500 grey levels, 6 mm 1-sigma, at the tip, flickering 40 %"),
        HardCondition("plume close", {"plume_level": 500.0, "plume_radius_mm": 6.0, "plume_flicker": 0.4,
                                      "plume_offset_mm": (-4.0, 0.0, 0.0)},
                      description="the same glow 4 mm closer to the distal marker"),
        HardCondition("plume on marker", {"plume_level": 600.0, "plume_radius_mm": 6.0, "plume_flicker": 0.4,
                                          "plume_offset_mm": (-8.0, 0.0, 0.0)},
                      description="a glow of 600 grey levels 8 mm short of the tip, over the distal marker's edge"),
        HardCondition("glare small", {"glare_marker": DISTAL_ID, "glare_level": 255.0, "glare_radius_mm": 1.0},
                      description="a saturated 1 mm disc on the distal marker"),
        HardCondition("glare", {"glare_marker": PROXIMAL_ID, "glare_level": 255.0, "glare_radius_mm": 2.0},
                      description="a saturated 2 mm disc on the proximal marker"),
        HardCondition("motion 10 ms", {"exposure_s": 0.01},
                      description="10 ms exposure, the joint swinging +-40 deg with a 2 s period (<= 126 deg/s)"),
        HardCondition("motion 30 ms", {"exposure_s": 0.03}, description="30 ms exposure, the same motion"),
        HardCondition("motion 60 ms", {"exposure_s": 0.06, "motion_samples": 11},
                      description="60 ms exposure, the same motion"),
    )
}


@dataclass(frozen=True)
class HardResult:
    """Per-frame scores of one condition (``err_deg`` NaN where a frame has no angle)."""

    condition: str
    err_deg: np.ndarray
    sigma_deg: np.ndarray
    flagged: np.ndarray  # bool
    statuses: tuple[str, ...]

    @property
    def frames(self) -> int:
        return int(self.err_deg.size)

    @property
    def measured(self) -> np.ndarray:
        return np.isfinite(self.err_deg)

    @property
    def measured_share(self) -> float:
        return float(self.measured.mean())

    @property
    def flagged_share(self) -> float:
        return float(self.flagged.mean())

    @property
    def wrong_unflagged(self) -> np.ndarray:
        """Indices of the frames with a wrong angle and no flag."""
        e = np.abs(np.nan_to_num(self.err_deg, nan=0.0))
        bad = (e > WRONG_SIGMAS * self.sigma_deg) & (e > WRONG_MIN_DEG) & ~self.flagged
        return np.flatnonzero(bad)

    def max_error_sigmas(self) -> float:
        """The largest |error| / sigma_deg of the unflagged frames with an angle."""
        m = self.measured & ~self.flagged
        return float(np.max(np.abs(self.err_deg[m]) / self.sigma_deg[m])) if m.any() else math.nan

    def rms_deg(self, unflagged_only: bool = False) -> float:
        m = self.measured & ~self.flagged if unflagged_only else self.measured
        return float(np.sqrt(np.mean(self.err_deg[m] ** 2))) if m.any() else math.nan

    def max_deg(self, unflagged_only: bool = False) -> float:
        m = self.measured & ~self.flagged if unflagged_only else self.measured
        return float(np.abs(self.err_deg[m]).max()) if m.any() else math.nan


def true_model(axis: str = "y") -> JointModel:
    """The simulated instrument's joint model with its true zero (what ``zero`` measures, without its noise)."""
    zero = prox_T_dist(instrument(axis), 0.0)
    return JointModel(axis=(0.0, 1.0, 0.0) if axis == "y" else (0.0, 0.0, 1.0)).with_zero(
        zero[:3, :3], 0.0, 1, zero[:3, 3])


def run_condition(
    condition: HardCondition | str, duration_s: float = 1.5, scene: str = "near", supersample: int = 2,
    seed: int = 0, amplitude_deg: float = 40.0, period_s: float = 2.0,
) -> HardResult:
    """Track a smooth +-``amplitude_deg`` motion under ``condition`` with the real tracker; score every frame."""
    c = CONDITIONS[condition] if isinstance(condition, str) else condition
    spec = with_imaging(SCENES[scene], supersample=supersample, **c.imaging)
    motion = Motion(kind="smooth", fps=30.0, duration_s=duration_s, amplitude_deg=amplitude_deg,
                    period_s=period_s)
    src = SimSource(motion, "y", spec, seed, pan_mm_s=c.pan_mm_s)
    tracker = Tracker(true_model("y"), src.camera, watch_axis=False)
    err, sig, flagged, statuses = [], [], [], []
    for frame, _, row in track(src, tracker):
        ok = row.status == Status.OK and row.edge_quality == QUALITY_OK
        flagged.append(not ok)
        statuses.append(str(row.status))
        has = row.angle_deg is not None and math.isfinite(row.angle_deg)
        err.append(row.angle_deg - frame.truth_deg if has else math.nan)
        sig.append(row.sigma_deg if has and math.isfinite(row.sigma_deg) else math.nan)
    return HardResult(c.name, np.array(err), np.array(sig), np.array(flagged), tuple(statuses))
