"""The status of a frame's angle: one value per frame, written to the CSV's ``status`` column."""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    """Why a frame has an angle, or why it has none. The values are the CSV's spelling."""

    OK = "ok"
    MISSING_PROXIMAL = "missing_proximal"
    MISSING_DISTAL = "missing_distal"
    MISSING_BOTH = "missing_both"
    AMBIGUOUS = "ambiguous"
    OUT_OF_LIMITS = "out_of_limits"
    HELD_PROXIMAL = "held_proximal"
    BAD_FRAME = "bad_frame"
    COASTING = "coasting"  # filtered: no measurement this frame, the angle predicted from the ones before
    STALE = "stale"  # filtered: no measurement for longer than the filter trusts its prediction

    @property
    def has_angle(self) -> bool:
        """Whether a frame with this status carries an angle a controller may use."""
        return self in ANGLE_STATUSES


#: statuses whose angle a controller may use
ANGLE_STATUSES = frozenset({Status.OK, Status.OUT_OF_LIMITS, Status.HELD_PROXIMAL, Status.COASTING})
