"""The simulated instrument as a frame source (``SOURCE`` = ``sim``): frames that carry the true angle.

The scenes and the renderer (``sim.scenes``) are imported when a simulated source is built, so that a command
that opens a real source loads none of them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import TYPE_CHECKING

from ..errors import SourceError

if TYPE_CHECKING:
    from ..joint.model import JointModel
    from .instrument import InstrumentGeometry
from ..io.frame import Frame


def known_joint(geometry: InstrumentGeometry, model: JointModel) -> JointModel:
    """``model`` with the true zero offset, hinge axis and hinge point of the simulated ``geometry`` (see
    ``SimSource.known_joint``); its markers, dictionary and limits are kept."""
    import numpy as np

    from .instrument import prox_T_dist

    rest = prox_T_dist(geometry, 0.0)
    point = geometry.prox_R_link @ np.asarray(geometry.hinge_point_mm, dtype=np.float64)
    known = model.without_calibration().with_zero(rest[:3, :3], 0.0, 0)
    return known.with_axis(geometry.true_axis, 0.0, 0).with_hinge(point, rest[:3, 3], 0.0)


def scene_spec(scene: object) -> object:
    """A simulated scene given by name (``sim.scenes.SCENES``) or as a ``SceneSpec``: the spec."""
    from .scenes import SCENES

    if not isinstance(scene, str):
        return scene
    if scene not in SCENES:
        raise SourceError(f"unknown simulated scene {scene!r}: use one of {', '.join(SCENES)}")
    return SCENES[scene]


class SimSource:
    """The built-in simulated instrument (``SOURCE`` = ``sim``): frames carry the true angle."""

    def __init__(self, motion: object | None = None, axis: str = "y", scene: object = "near", seed: int = 0,
                 occlude: dict[int, tuple[float, float]] | None = None,
                 mount_error_deg: tuple[float, float, float] | None = None, axis_tilt_deg: float = 0.0,
                 axis_tilt_direction_deg: float = 0.0, pan_mm_s: tuple[float, float] = (0.0, 0.0),
                 link_markers: tuple[tuple[int, ...], tuple[int, ...]] = ((), ()), tour: bool = False,
                 ids: tuple[int, int] = (30, 42)) -> None:
        """``scene``: a name of ``jointvision.sim.scenes.SCENES`` or a ``SceneSpec``; ``axis_tilt_deg``: the
        proximal marker's placement error (the hinge axis tilted in its frame, see ``sim.scenes.instrument``);
        ``pan_mm_s``: the camera's drift (``sim.scenes.sequence``), which takes the markers out of the view;
        ``link_markers``: the ids of further markers on the proximal and the distal link (at
        ``sim.scenes.link_marker_place``); ``tour``: the camera goes around the instrument; ``ids``: the
        proximal and distal markers' ids."""
        from .motion import Motion
        from .scenes import instrument, sim_camera, with_link_markers

        scene = scene_spec(scene)
        if axis not in ("y", "z"):
            raise SourceError(f"the simulated instrument bends about y or z, not {axis!r}")
        self.motion = motion if motion is not None else Motion()
        self.axis, self.scene, self.seed, self.occlude = axis, scene, seed, occlude
        self.pan_mm_s = (float(pan_mm_s[0]), float(pan_mm_s[1]))
        geom = instrument(axis, mount_error_deg, axis_tilt_deg, axis_tilt_direction_deg)
        self.geometry = with_link_markers(replace(geom, proximal_id=int(ids[0]), distal_id=int(ids[1])),
                                          *link_markers)
        self.tour = tour
        self.camera = sim_camera(scene.width, scene.height)
        self._n = len(self.motion.angles()[0])

    def __len__(self) -> int:
        return self._n

    def known_joint(self, model: JointModel) -> JointModel:
        """``model`` with what the simulated scene knows of its joint: the zero offset (the distal marker's
        placement error), the hinge axis and a point of it, in the proximal marker's frame, as 'zero' and 'hinge'
        would measure them without error."""
        return known_joint(self.geometry, model)

    def __iter__(self) -> Iterator[Frame]:
        from .scenes import sequence

        frames = sequence(
            self.motion, self.axis, self.scene, self.seed, occlude=self.occlude, geometry=self.geometry,
            pan_mm_s=self.pan_mm_s, tour=self.tour,
        )
        for i, (t, f) in enumerate(frames):
            yield Frame(f.image, t, i, "", truth_deg=f.angle_deg)

    def close(self) -> None:
        pass


class SimChainSource:
    """The built-in simulated instrument with joints in series (``SOURCE`` = ``sim`` with ``--chain``): joint k
    bends about y between the markers ``ids[k]`` and ``ids[k + 1]``, each joint the simulated single joint
    (its distal marker glued off as for 'zero'); frames carry every joint's true angle (``sim.scenes.
    chain_angles``)."""

    def __init__(self, ids: tuple[int, ...], motion: object | None = None, scene: object = "near", seed: int = 0,
                 occlude: dict[int, tuple[float, float]] | None = None) -> None:
        from .motion import Motion
        from .scenes import instrument, sim_camera

        scene = scene_spec(scene)
        self.motion = motion if motion is not None else Motion()
        self.scene, self.seed, self.occlude = scene, seed, occlude
        base = instrument("y")
        self.joints = [replace(base, proximal_id=int(a), distal_id=int(b)) for a, b in zip(ids, ids[1:], strict=False)]
        self.camera = sim_camera(scene.width, scene.height)  # type: ignore[attr-defined]
        self._n = len(self.motion.angles()[0])  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Frame]:
        from .scenes import chain_sequence

        for i, (t, f) in enumerate(chain_sequence(self.motion, self.joints, self.scene, self.seed,  # type: ignore[arg-type]
                                                  self.occlude)):
            yield Frame(f.image, t, i, "", truth_chain_deg=f.angles_deg)

    def close(self) -> None:
        pass
