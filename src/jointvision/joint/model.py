"""JointModel (markers, hinge axis, zero offset, limits, hinge point), its file (TOML) and option overrides."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..errors import ConfigError
from ..files import Fields, read_toml, write_text_atomic
from ..geometry import axis_to_text, check_axis, make_transform, matrix_to_rotvec, parse_axis, rotvec_to_matrix
from ..markers import DEFAULT_DICTIONARY
from ..markers.dictionary import MarkerDictionary, load_dictionary

#: largest marker side accepted, mm
MAX_MARKER_MM = 1000.0
#: largest length of a position in the joint file (distal offset, hinge point), mm
MAX_OFFSET_MM = 10_000.0


@dataclass(frozen=True)
class LinkMarker:
    """A further marker on a link, beside the link's first marker (``proximal_id`` or ``distal_id``).

    rotvec_deg, position_mm : its pose link_T_marker in the link's frame, which is the frame of the link's first
        marker (rotation vector in deg, origin in mm); None while not known (``jointvision learn-markers``
        measures it from a calibration sequence)
    fit_frames, fit_rms_px : what it was learned from: the frames fitted together and their corners' RMS
        reprojection error (px)
    """

    marker_id: int
    marker_mm: float = 9.0
    rotvec_deg: tuple[float, float, float] | None = None
    position_mm: tuple[float, float, float] | None = None
    fit_frames: int | None = None
    fit_rms_px: float | None = None

    def __post_init__(self) -> None:
        v = self.marker_id
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ConfigError(f"a link marker's id must be a whole number >= 0, got {v!r}")
        object.__setattr__(self, "marker_id", int(v))
        if not (isinstance(self.marker_mm, int | float) and math.isfinite(self.marker_mm)
                and 0 < self.marker_mm <= MAX_MARKER_MM):
            raise ConfigError(f"marker {v}: size must be a length in (0, {MAX_MARKER_MM:g}] mm, got {self.marker_mm}")
        if (self.rotvec_deg is None) != (self.position_mm is None):
            raise ConfigError(f"marker {v}: give both rotvec_deg and position_mm, or neither (to learn them)")
        for name, bound in (("rotvec_deg", 180.0 + 1e-6), ("position_mm", MAX_OFFSET_MM)):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) > bound:
                raise ConfigError(f"marker {v}: {name} must be three finite numbers of length <= {bound:g}, "
                                  f"got {getattr(self, name)}")
            object.__setattr__(self, name, tuple(float(x) for x in a))

    @property
    def known(self) -> bool:
        """Whether its pose on the link is known."""
        return self.rotvec_deg is not None

    @property
    def link_T_marker(self) -> np.ndarray:
        """Its pose in the link's frame, shape (4, 4), mm (raises ConfigError while not known)."""
        if self.rotvec_deg is None or self.position_mm is None:
            raise ConfigError(f"the pose of marker {self.marker_id} on its link is not known: measure it with "
                              "'jointvision learn-markers'")
        return make_transform(rotvec_to_matrix(np.radians(self.rotvec_deg)), np.asarray(self.position_mm))

    def learned(self, link_T_marker: np.ndarray, frames: int, rms_px: float) -> LinkMarker:
        """This marker with its pose measured."""
        return replace(self, rotvec_deg=tuple(float(v) for v in np.degrees(matrix_to_rotvec(link_T_marker[:3, :3]))),
                       position_mm=tuple(float(v) for v in link_T_marker[:3, 3]), fit_frames=int(frames),
                       fit_rms_px=float(rms_px))

    def to_toml(self) -> dict:
        d: dict = {"id": self.marker_id, "marker_mm": self.marker_mm}
        for key in ("rotvec_deg", "position_mm"):
            if getattr(self, key) is not None:
                d[key] = list(getattr(self, key))
        for key in ("fit_frames", "fit_rms_px"):
            if getattr(self, key) is not None:
                d[key] = getattr(self, key)
        return d


#: the links of a joint, in the order of ``JointModel.links``
LINKS = ("proximal", "distal")


@dataclass(frozen=True)
class JointModel:
    """What the estimator must know about the instrument.

    platform_mm : side of the white platform each marker is printed on (None: the marker plus a 1 mm
        margin each way, as 'jointvision markers' prints 9 mm markers)
    axis : nominal hinge axis in the proximal marker frame (unit vector; ``--axis``, the starting guess of
        ``hinge``)
    zero_rotvec_deg : prox_R_dist with the joint locked at 0 deg, as a rotation vector in degrees
    calibrated_axis : the hinge axis's direction measured by ``hinge`` (proximal marker frame), with its 1-sigma
        uncertainty in deg and the number of frames it was estimated from; when set, the angle is measured
        about it (``angle_axis``)
    rest_offset_mm : the distal marker origin in the proximal marker frame at 0 deg
    hinge_point_mm : a point of the hinge axis in the proximal marker frame
    proximal_markers, distal_markers : further markers on each link (any number, ``LinkMarker``); the angle uses
        every visible marker of a link whose pose on the link is known, so it survives any one marker hidden.
        Frames and calibrations stay those of the first markers (``proximal_id``, ``distal_id``).
    """

    dictionary: str = DEFAULT_DICTIONARY
    proximal_id: int = 30
    distal_id: int = 42
    marker_mm: float = 9.0
    platform_mm: float | None = None
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    zero_rotvec_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    limits_deg: tuple[float, float] = (-90.0, 90.0)
    zero_spread_deg: float | None = None
    zero_frames: int | None = None
    rest_offset_mm: tuple[float, float, float] | None = None
    hinge_point_mm: tuple[float, float, float] | None = None
    hinge_rms_mm: float | None = None
    calibrated_axis: tuple[float, float, float] | None = None
    calibrated_axis_sigma_deg: float | None = None
    calibrated_axis_frames: int | None = None
    proximal_markers: tuple[LinkMarker, ...] = ()
    distal_markers: tuple[LinkMarker, ...] = ()

    def __post_init__(self) -> None:
        for role in ("proximal_id", "distal_id"):
            v = getattr(self, role)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ConfigError(f"{role.replace('_', ' ')} must be a whole number >= 0, got {v!r}")
            object.__setattr__(self, role, int(v))
        if self.proximal_id == self.distal_id:
            raise ConfigError(f"proximal and distal ids must differ (both are {self.proximal_id})")
        for link in LINKS:
            extra = getattr(self, f"{link}_markers")
            if not all(isinstance(e, LinkMarker) for e in extra):
                raise ConfigError(f"{link} markers must be LinkMarker values")
            object.__setattr__(self, f"{link}_markers", tuple(extra))
        ids = self.marker_ids
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ConfigError(f"marker id(s) {', '.join(map(str, dup))} used more than once: every marker of the "
                              "joint needs its own id")
        if not (isinstance(self.marker_mm, int | float) and math.isfinite(self.marker_mm)
                and 0 < self.marker_mm <= MAX_MARKER_MM):
            raise ConfigError(f"marker size must be a length in (0, {MAX_MARKER_MM:g}] mm, got {self.marker_mm}")
        platform = self.platform_mm
        if platform is not None and not (isinstance(platform, int | float) and math.isfinite(platform)
                                         and self.marker_mm <= platform <= 4 * self.marker_mm):
            raise ConfigError(f"the platform ({self.platform_mm} mm) must be at least as large as the marker "
                              f"({self.marker_mm} mm) and at most 4 times as large")
        try:
            axis = check_axis(self.axis)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        object.__setattr__(self, "axis", tuple(float(a) for a in axis))
        if self.calibrated_axis is not None:
            try:
                cal = check_axis(self.calibrated_axis)
            except ValueError as exc:
                raise ConfigError(f"calibrated hinge axis: {exc}") from None
            if cal @ axis <= 0:
                raise ConfigError(
                    f"the calibrated hinge axis {axis_to_text(cal)} points away from the nominal axis "
                    f"{axis_to_text(axis)}: the angle's sign would flip"
                )
            object.__setattr__(self, "calibrated_axis", tuple(float(a) for a in cal))
        lo, hi = (float(v) for v in self.limits_deg)
        if not (math.isfinite(lo) and math.isfinite(hi) and -180.0 <= lo < hi <= 180.0):
            raise ConfigError(f"joint limits must be increasing, within -180..180 deg, got {self.limits_deg}")
        object.__setattr__(self, "limits_deg", (lo, hi))
        for name, bound in (("zero_rotvec_deg", 180.0 + 1e-6), ("rest_offset_mm", MAX_OFFSET_MM),
                            ("hinge_point_mm", MAX_OFFSET_MM)):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) > bound:
                raise ConfigError(f"{name} must be three finite numbers of length <= {bound:g}, got {v}")
            object.__setattr__(self, name, tuple(float(x) for x in a))

    @property
    def marker_ids(self) -> tuple[int, ...]:
        """Every marker id of the joint: the proximal link's (first marker first), then the distal link's."""
        return (self.proximal_id, *(e.marker_id for e in self.proximal_markers),
                self.distal_id, *(e.marker_id for e in self.distal_markers))

    def link_markers(self, link: str) -> list[tuple[int, float, np.ndarray]]:
        """(id, side in mm, link_T_marker (4, 4)) of the link's markers whose pose on it is known, the first
        marker (the link's frame) first."""
        first = (self.proximal_id if link == "proximal" else self.distal_id, self.marker_mm, np.eye(4))
        return [first] + [(e.marker_id, e.marker_mm, e.link_T_marker) for e in getattr(self, f"{link}_markers")
                          if e.known]

    @property
    def has_marker_sets(self) -> bool:
        """Whether a link carries more than one marker."""
        return bool(self.proximal_markers or self.distal_markers)

    def role(self, marker_id: int) -> str:
        """How a marker is named in flags and messages: 'proximal', 'distal' for the first markers,
        'proximal 31' for a further one, the bare id for one not of the joint."""
        if marker_id == self.proximal_id:
            return "proximal"
        if marker_id == self.distal_id:
            return "distal"
        for link in LINKS:
            if any(e.marker_id == marker_id for e in getattr(self, f"{link}_markers")):
                return f"{link} {marker_id}"
        return str(marker_id)

    def check_ids(self, dictionary: MarkerDictionary, joint_name: str = "") -> None:
        """Raise ConfigError naming the first of the joint's markers whose id ``dictionary`` does not have
        (``joint_name``: the joint's name in a chain, put before the marker's role)."""
        for marker_id in self.marker_ids:
            dictionary.check_id(marker_id, f"{joint_name} {self.role(marker_id)}".strip())

    def first_markers_only(self) -> JointModel:
        """This model without the links' further markers (the zero and the hinge are measured on the first
        markers, whose frames are the links')."""
        return replace(self, proximal_markers=(), distal_markers=())

    def with_link_markers(self, link: str, markers: tuple[LinkMarker, ...]) -> JointModel:
        """This model with the link's further markers replaced."""
        return replace(self, **{f"{link}_markers": tuple(markers)})

    @property
    def angle_axis(self) -> tuple[float, float, float]:
        """The axis the angle is measured about: the calibrated direction when known, else the nominal axis."""
        return self.calibrated_axis if self.calibrated_axis is not None else self.axis

    @property
    def platform_margin(self) -> float:
        """The platform's white margin beyond the marker, in marker sides."""
        platform = self.marker_mm + 2.0 if self.platform_mm is None else self.platform_mm
        return (platform - self.marker_mm) / 2.0 / self.marker_mm

    @property
    def zero_R(self) -> np.ndarray:
        """prox_R_dist at 0 deg, shape (3, 3)."""
        return rotvec_to_matrix(np.radians(self.zero_rotvec_deg))

    @property
    def has_zero(self) -> bool:
        """Whether the zero offset was measured (``zero``) rather than assumed."""
        return self.zero_frames is not None

    @property
    def has_hinge(self) -> bool:
        return self.hinge_point_mm is not None and self.rest_offset_mm is not None

    def with_zero(
        self, prox_R_dist: np.ndarray, spread_deg: float, frames: int, rest_offset_mm: np.ndarray | None = None
    ) -> JointModel:
        """This model with a new zero offset (and the distal marker's position at 0 deg, when measured).
        A new zero invalidates the hinge point, which was measured relative to the old one; the calibrated
        axis direction is kept (it belongs to the proximal marker's frame, whatever the distal marker's zero)."""
        return replace(
            self,
            zero_rotvec_deg=tuple(float(v) for v in np.degrees(matrix_to_rotvec(prox_R_dist))),
            zero_spread_deg=float(spread_deg),
            zero_frames=int(frames),
            rest_offset_mm=None if rest_offset_mm is None else tuple(float(v) for v in rest_offset_mm),
            hinge_point_mm=None,
            hinge_rms_mm=None,
        )

    def with_axis(self, axis: np.ndarray, sigma_deg: float, frames: int) -> JointModel:
        """This model with a calibrated hinge axis direction; the hinge point (located about another axis) is
        dropped."""
        return replace(
            self,
            calibrated_axis=tuple(float(v) for v in check_axis(axis)),
            calibrated_axis_sigma_deg=float(sigma_deg),
            calibrated_axis_frames=int(frames),
            hinge_point_mm=None,
            hinge_rms_mm=None,
        )

    def without_calibration(self) -> JointModel:
        """This model without what 'hinge' measured (axis direction and hinge point)."""
        return replace(self, calibrated_axis=None, calibrated_axis_sigma_deg=None, calibrated_axis_frames=None,
                       hinge_point_mm=None, hinge_rms_mm=None)

    def with_hinge(self, hinge_point_mm: np.ndarray, rest_offset_mm: np.ndarray, rms_mm: float) -> JointModel:
        """This model with the hinge point located (about ``angle_axis``)."""
        return replace(
            self,
            hinge_point_mm=tuple(float(v) for v in hinge_point_mm),
            rest_offset_mm=tuple(float(v) for v in rest_offset_mm),
            hinge_rms_mm=float(rms_mm),
        )

    def without_hinge(self) -> JointModel:
        """The rotation-only model: the same zero, no hinge point."""
        return replace(self, hinge_point_mm=None, rest_offset_mm=None, hinge_rms_mm=None)

    def with_overrides(
        self, dictionary: str | None = None, proximal_id: int | None = None, distal_id: int | None = None,
        marker_mm: float | None = None, axis: str | None = None, platform_mm: float | None = None,
    ) -> tuple[JointModel, list[str]]:
        """This model with the options given on the command line; returns (model, warnings).

        The hinge was measured with the file's markers and axis: options that change them drop it."""

        changes: dict[str, Any] = {}
        if dictionary is not None:
            changes["dictionary"] = load_dictionary(dictionary).spec
        if proximal_id is not None:
            changes["proximal_id"] = proximal_id
        if distal_id is not None:
            changes["distal_id"] = distal_id
        if marker_mm is not None:
            changes["marker_mm"] = marker_mm
        if platform_mm is not None:
            changes["platform_mm"] = platform_mm
        if axis is not None:
            try:
                changes["axis"] = tuple(parse_axis(axis))
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if not changes:
            return self, []
        model = replace(self, **changes)
        notes = []
        calibrated = self.hinge_point_mm is not None or self.calibrated_axis is not None
        if calibrated and any(
            k in changes and changes[k] != getattr(self, k) for k in ("axis", "marker_mm", "proximal_id", "distal_id")
        ):
            # the hinge was measured with the file's markers and about its axis: it does not hold for other ones
            model = replace(model.without_calibration(), rest_offset_mm=None)
            notes.append("the options change the joint file's markers or axis: its hinge is not used (neither its "
                         "point nor its calibrated axis)")
        return model, notes

    def to_toml(self) -> dict:
        d: dict = {
            "dictionary": self.dictionary,
            "proximal_id": self.proximal_id,
            "distal_id": self.distal_id,
            "marker_mm": self.marker_mm,
            **({"platform_mm": self.platform_mm} if self.platform_mm is not None else {}),
            "axis": axis_to_text(np.array(self.axis)),
            "limits_deg": list(self.limits_deg),
            "zero": {"rotvec_deg": list(self.zero_rotvec_deg)},
        }
        if self.zero_spread_deg is not None:
            d["zero"]["spread_deg"] = self.zero_spread_deg
        if self.zero_frames is not None:
            d["zero"]["frames"] = self.zero_frames
        if self.rest_offset_mm is not None:
            d["zero"]["distal_offset_mm"] = list(self.rest_offset_mm)
        hinge: dict = {}
        if self.calibrated_axis is not None:
            hinge["axis"] = list(self.calibrated_axis)
            if self.calibrated_axis_sigma_deg is not None:
                hinge["axis_sigma_deg"] = self.calibrated_axis_sigma_deg
            if self.calibrated_axis_frames is not None:
                hinge["axis_frames"] = self.calibrated_axis_frames
        if self.hinge_point_mm is not None:
            hinge["point_mm"] = list(self.hinge_point_mm)
            if self.hinge_rms_mm is not None:
                hinge["fit_rms_mm"] = self.hinge_rms_mm
        if hinge:
            d["hinge"] = hinge
        for link in LINKS:
            extra = getattr(self, f"{link}_markers")
            if extra:
                d[link] = {"markers": [e.to_toml() for e in extra]}
        return d


JOINT_FILE_HEADER = (
    "# jointvision joint file: markers, hinge axis (proximal marker frame) and zero offset\n"
    "# axis: the nominal hinge axis (--axis); hinge.axis, when present, is the one the angle is measured about\n"
    "# zero.rotvec_deg: relative rotation prox_R_dist with the joint locked at 0 deg (rotation vector, deg)\n"
    "# zero.distal_offset_mm: distal marker origin in the proximal marker frame at 0 deg\n"
    "# hinge.axis: the hinge axis's direction measured from a sweep (from 'jointvision hinge'), unit vector;\n"
    "#   hinge.axis_sigma_deg: its 1-sigma uncertainty (deg), hinge.axis_frames: frames it was measured from\n"
    "# hinge.point_mm: a point of the hinge axis in the proximal marker frame (from 'jointvision hinge')\n"
    "# [[proximal.markers]], [[distal.markers]]: further markers on a link: id, marker_mm, and their pose in the\n"
    "#   frame of the link's first marker (rotvec_deg, position_mm; from 'jointvision learn-markers' or given)\n"
)
_TOP_KEYS = {"dictionary", "proximal_id", "distal_id", "marker_mm", "platform_mm", "axis", "limits_deg", "zero",
             "hinge", "proximal", "distal"}
_ZERO_KEYS = {"rotvec_deg", "spread_deg", "frames", "distal_offset_mm"}
_HINGE_KEYS = {"point_mm", "fit_rms_mm", "axis", "axis_sigma_deg", "axis_frames"}
_LINK_KEYS = {"markers"}
_MARKER_KEYS = {"id", "marker_mm", "rotvec_deg", "position_mm", "fit_frames", "fit_rms_px"}


def save_joint(model: JointModel, path: str | Path) -> None:
    """Write the joint file (TOML), atomically."""
    write_text_atomic(path, JOINT_FILE_HEADER + tomli_w.dumps(model.to_toml()))


def _unknown(f: Fields, known: set[str]) -> None:
    extra = sorted(set(f.data) - known)
    if extra:
        where = f"table '{f.prefix.rstrip('.')}'" if f.prefix else "the file"
        raise ConfigError(f"{f.source}: unknown field(s) {', '.join(extra)} in {where} (known: "
                          f"{', '.join(sorted(known))})")


def _axis_field(f: Fields, key: str, default: str | None) -> tuple[float, float, float] | None:
    """An axis given as text (x, -y, 'ax,ay,az') or as a list of three numbers."""
    value = f.data.get(key, default)
    if value is None:
        return None
    if isinstance(value, str):
        try:
            a = parse_axis(value)
        except ValueError as exc:
            raise ConfigError(f"{f.name(key)}: {exc}") from None
    else:
        try:
            a = check_axis(f.numbers(key, 3))
        except ValueError as exc:
            raise ConfigError(f"{f.name(key)}: {exc}") from None
    return (float(a[0]), float(a[1]), float(a[2]))


def load_joint(path: str | Path) -> JointModel:
    """Read a joint file written by ``save_joint`` (``jointvision zero``); every field is checked."""
    f = Fields(read_toml(path, "joint file", " (write one with 'jointvision zero')"), path)
    _unknown(f, _TOP_KEYS)
    if not f.has("zero"):
        raise ConfigError(f"{path}: no [zero] table: measure the zero offset with 'jointvision zero'")
    zero, hinge = f.table("zero"), f.table("hinge")
    _unknown(zero, _ZERO_KEYS)
    _unknown(hinge, _HINGE_KEYS)
    d = JointModel()
    axis = _axis_field(f, "axis", "y")
    calibrated = _axis_field(hinge, "axis", None)
    limits = f.numbers("limits_deg", 2, d.limits_deg, lo=-180.0, hi=180.0)
    if not limits[0] < limits[1]:
        raise ConfigError(f"{f.name('limits_deg')} must be increasing, got {list(limits)}")
    values = {
        "dictionary": f.string("dictionary", d.dictionary),
        "proximal_id": f.integer("proximal_id", d.proximal_id, lo=0),
        "distal_id": f.integer("distal_id", d.distal_id, lo=0),
        "marker_mm": f.number("marker_mm", d.marker_mm, lo=0.0, lo_open=True, hi=MAX_MARKER_MM),
        "platform_mm": f.optional_number("platform_mm", lo=0.0, lo_open=True, hi=4 * MAX_MARKER_MM),
        "axis": axis,
        "limits_deg": limits,
        "zero_rotvec_deg": zero.numbers("rotvec_deg", 3, lo=-180.0, hi=180.0),
        "zero_spread_deg": zero.optional_number("spread_deg", lo=0.0, hi=180.0),
        "zero_frames": zero.integer("frames", None, lo=0),
        "rest_offset_mm": zero.optional_numbers("distal_offset_mm", 3, lo=-MAX_OFFSET_MM, hi=MAX_OFFSET_MM),
        "hinge_point_mm": hinge.optional_numbers("point_mm", 3, lo=-MAX_OFFSET_MM, hi=MAX_OFFSET_MM),
        "hinge_rms_mm": hinge.optional_number("fit_rms_mm", lo=0.0),
        "calibrated_axis": calibrated,
        "calibrated_axis_sigma_deg": hinge.optional_number("axis_sigma_deg", lo=0.0, hi=180.0),
        "calibrated_axis_frames": hinge.integer("axis_frames", None, lo=0),
    }
    for link in LINKS:
        table = f.table(link)
        _unknown(table, _LINK_KEYS)
        extra = []
        for e in table.tables("markers"):
            _unknown(e, _MARKER_KEYS)
            fields = (e.integer("id", lo=0),
                      e.number("marker_mm", values["marker_mm"], lo=0.0, lo_open=True, hi=MAX_MARKER_MM),
                      e.optional_numbers("rotvec_deg", 3, lo=-180.0, hi=180.0),
                      e.optional_numbers("position_mm", 3, lo=-MAX_OFFSET_MM, hi=MAX_OFFSET_MM),
                      e.integer("fit_frames", None, lo=0), e.optional_number("fit_rms_px", lo=0.0))
            try:
                extra.append(LinkMarker(*fields))
            except ConfigError as exc:
                raise ConfigError(f"{path}: {e.prefix.rstrip('.')}: {exc}") from None
        values[f"{link}_markers"] = tuple(extra)
    if values["hinge_point_mm"] is not None and values["rest_offset_mm"] is None:
        raise ConfigError(f"{path}: [hinge] point_mm needs [zero] distal_offset_mm: measure 'zero' again")
    try:
        return JointModel(**values)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_model(joint_path: Path | None, **overrides: Any) -> tuple[JointModel, list[str]]:
    """The joint file (or the defaults) with the command line's options applied, its ids checked against its
    dictionary; returns (model, notes)."""

    base = load_joint(joint_path) if joint_path is not None else JointModel()
    model, notes = base.with_overrides(**overrides)
    model.check_ids(load_dictionary(model.dictionary))
    return model, notes
