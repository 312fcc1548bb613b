"""Joint chains: instruments with two or more joints in series, each joint between two links with markers.

A chain file (TOML) names its joints in order from the base, each with its own joint file (markers, zero,
hinge; measured with 'zero', 'hinge' and 'learn-markers' like any joint):

    [[joints]]
    name = "wrist"
    file = "wrist.toml"      # relative to the chain file
    [[joints]]
    name = "tip"
    file = "tip.toml"

Joint k's distal link is joint k + 1's proximal link: they carry the same markers (joint k's ``distal_id`` is
joint k + 1's ``proximal_id``, and its further distal markers are joint k + 1's further proximal ones). Every
joint's angle is estimated from the same detections, each by its own ``JointEstimator``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..files import Fields, read_toml
from ..markers.detect import MarkerDetection
from .estimator import EstimatorSettings, JointEstimate, JointEstimator
from .model import JointModel, load_joint

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class ChainModel:
    """The joints of a chain, from the base to the tip, each with the name its CSV columns start with."""

    names: tuple[str, ...]
    joints: tuple[JointModel, ...]

    def __post_init__(self) -> None:
        if len(self.joints) < 2 or len(self.names) != len(self.joints):
            raise ConfigError(f"a chain needs two or more joints, each named; got {len(self.joints)} joint(s)")
        for name in self.names:
            if not _NAME.match(name):
                raise ConfigError(f"joint name {name!r}: use letters, digits and _ (starting with a letter); it "
                                  "starts the joint's CSV column names")
        if len(set(self.names)) != len(self.names):
            raise ConfigError(f"joint names must differ, got {', '.join(self.names)}")
        for a in self.names:
            for b in self.names:
                if b.startswith(a + "_"):
                    raise ConfigError(f"joint names {a} and {b}: {b} starts with {a}_, so their CSV columns can "
                                      f"coincide ({b}_angle_deg is also {a}'s alt_angle_deg column): rename one")
        first = self.joints[0]
        for k, (a, b) in enumerate(zip(self.joints, self.joints[1:], strict=False)):
            na, nb = self.names[k], self.names[k + 1]
            if b.dictionary != first.dictionary:
                raise ConfigError(f"joint {nb}: dictionary {b.dictionary} is not {first.dictionary}: one chain, "
                                  "one dictionary")
            shared_a = (a.distal_id, *sorted(e.marker_id for e in a.distal_markers))
            shared_b = (b.proximal_id, *sorted(e.marker_id for e in b.proximal_markers))
            if shared_a != shared_b:
                raise ConfigError(
                    f"the link between joints {na} and {nb} must carry the same markers in both joint files: "
                    f"{na}'s distal markers are {', '.join(map(str, shared_a))}, {nb}'s proximal markers are "
                    f"{', '.join(map(str, shared_b))}")
            if a.marker_mm != b.marker_mm:
                raise ConfigError(f"the marker {a.distal_id} between joints {na} and {nb} has two sizes: "
                                  f"{a.marker_mm} and {b.marker_mm} mm")
        owners: dict[int, set[int]] = {}
        for k, j in enumerate(self.joints):
            for i in j.marker_ids:
                owners.setdefault(i, set()).add(k)
        for i, ks in owners.items():
            if len(ks) > 1 and not (len(ks) == 2 and max(ks) - min(ks) == 1):
                raise ConfigError(f"marker {i} appears in joints {', '.join(self.names[k] for k in sorted(ks))}: "
                                  "only the link between two neighbouring joints shares markers")

    @property
    def marker_ids(self) -> tuple[int, ...]:
        """Every marker id of the chain, once, from the base to the tip."""
        seen: dict[int, None] = {}
        for j in self.joints:
            for i in j.marker_ids:
                seen.setdefault(i, None)
        return tuple(seen)


_CHAIN_KEYS = {"joints"}
_JOINT_KEYS = {"name", "file"}


def load_chain(path: str | Path) -> ChainModel:
    """Read a chain file and its joints' files (relative paths are relative to the chain file)."""
    f = Fields(read_toml(path, "chain file"), path)
    extra = sorted(set(f.data) - _CHAIN_KEYS)
    if extra:
        raise ConfigError(f"{path}: unknown field(s) {', '.join(extra)} (known: joints)")
    names, joints = [], []
    for t in f.tables("joints"):
        extra = sorted(set(t.data) - _JOINT_KEYS)
        if extra:
            raise ConfigError(f"{path}: unknown field(s) {', '.join(extra)} in {t.prefix.rstrip('.')} (known: file, "
                              "name)")
        names.append(t.string("name"))
        file = Path(t.string("file"))
        joints.append(load_joint(file if file.is_absolute() else Path(path).parent / file))
    try:
        return ChainModel(tuple(names), tuple(joints))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


class ChainEstimator:
    """Every joint's angle of one frame. Joint k > 0 has a moving proximal link: its pose is never held in the
    place of a hidden one (``hold_s`` 0), so a hidden proximal link leaves that joint's angle unknown."""

    def __init__(self, chain: ChainModel, K: np.ndarray, settings: EstimatorSettings | None = None) -> None:
        base = settings or EstimatorSettings()
        self.chain = chain
        self.estimators = [
            JointEstimator(j, K, base if k == 0 else replace(base, hold_s=0.0))
            for k, j in enumerate(chain.joints)
        ]

    def reset(self) -> None:
        for e in self.estimators:
            e.reset()

    def estimate(self, detections: list[MarkerDetection], t_s: float | None = None) -> list[JointEstimate]:
        """One estimate per joint, from the base to the tip."""
        return [e.estimate(detections, t_s) for e in self.estimators]
