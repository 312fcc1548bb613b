"""Inputs of the commands: SOURCE opened with its camera (a camera index, a video, images or the simulated
instrument), the simulator's options, the joint file with the command line's overrides."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..camera.checks import check_camera
from ..camera.io import load_camera
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..io.capture import CameraCapture, CameraSettings
from ..io.frame import FrameSource, check_fps
from ..io.images import ImageFiles
from ..io.sources import check_source_found, open_source
from ..io.threads import FirstFrames, Paced, threaded
from ..joint.chain import ChainModel
from ..joint.model import JointModel
from ..sim.motion import Motion
from ..sim.source import SimChainSource, SimSource, scene_spec

#: progress callback: (frames done, frames in all or None, a short text)
Progress = Callable[[int, int | None, str], None]


#: frames that 'zero' and 'hinge' take from a live camera unless told otherwise
LIVE_FRAMES = 60



def count_frames(source: object) -> int | None:
    n = len(source) if hasattr(source, "__len__") else 0  # type: ignore[arg-type]
    return n or None


# -------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class SimOptions:
    """The simulated instrument as a source (``SOURCE`` = ``sim``)."""

    motion: Motion = field(default_factory=Motion)
    scene: str = "near"
    seed: int = 0
    occlude: dict[int, tuple[float, float]] | None = None
    tour: bool = False  # the camera goes around the instrument (a sequence to learn marker sets from)
    condition: str | None = None  # a hard scene of ``sim.hard.CONDITIONS`` (smear, plume, glare, motion blur)


@dataclass
class Input:
    """An opened source with its camera; ``files`` are the input files (the output guard protects them) and
    ``notes`` the warnings found on the way (a camera file that fails its checks)."""

    source: FrameSource
    camera: CameraModel
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    kind: str = "files"  # "files", "video", "camera" or "sim"
    granted: dict[str, object] = field(default_factory=dict)  # a live camera's actual settings
    known_model: JointModel | None = None  # the simulated scene's own zero and hinge (``SimSource.known_joint``)

    @property
    def is_sim(self) -> bool:
        return self.kind == "sim"


def sim_axis(model: JointModel) -> str:
    """'y' or 'z': the simulated instrument bends about one of those; ConfigError for other axes."""
    for name, vec in (("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        if all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(model.axis, vec, strict=True)):
            return name
    raise ConfigError("the simulated instrument bends about y or z: use --axis y or --axis z with 'sim'")


def sim_scene(sim: SimOptions) -> tuple[object, tuple[float, float]]:
    """The simulated scene (a name, or its spec changed by the hard condition) and the camera's drift, mm/s."""
    if sim.condition is None:
        return sim.scene, (0.0, 0.0)
    from ..sim.hard import CONDITIONS
    from ..sim.scenes import with_imaging

    c = CONDITIONS.get(sim.condition)
    if c is None:
        raise ConfigError(f"--sim-condition must be one of {', '.join(CONDITIONS)}, got {sim.condition!r}")
    return with_imaging(scene_spec(sim.scene), **c.imaging), c.pan_mm_s


def parse_hidden(specs: Sequence[str]) -> dict[int, tuple[float, float]] | None:
    """``--sim-hide`` values 'ID:START-END' (s) -> {id: (start_s, end_s)}; ConfigError for a malformed one."""
    hidden: dict[int, tuple[float, float]] = {}
    for spec in specs:
        try:
            marker, span = spec.split(":")
            start, end = span.split("-")
            i, t0, t1 = int(marker), float(start), float(end)
        except ValueError:
            raise ConfigError(f"--sim-hide takes ID:START-END (s), e.g. 30:2-4; got {spec!r}") from None
        if i < 0 or not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1):
            raise ConfigError(f"--sim-hide {spec!r}: the id must be >= 0 and 0 <= START < END")
        hidden[i] = (t0, t1)
    return hidden or None


def check_hidden(hidden: dict[int, tuple[float, float]] | None, scene_ids: Sequence[int]) -> None:
    """ConfigError when ``--sim-hide`` names a marker the simulated scene does not show."""
    absent = sorted(set(hidden or {}) - set(scene_ids))
    if absent:
        raise ConfigError(f"--sim-hide: marker(s) {', '.join(map(str, absent))} not in the simulated scene (its "
                          f"markers: {', '.join(map(str, scene_ids))})")


def sim_link_markers(model: JointModel) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The ids of the further markers the simulated instrument carries for ``model`` (its marker sets)."""
    return (tuple(e.marker_id for e in model.proximal_markers), tuple(e.marker_id for e in model.distal_markers))


def open_input(
    spec: str, model: JointModel, camera_path: Path | None = None, fps: float | None = None,
    sim: SimOptions | None = None, frames: int | None = None, live_frames: int | None = None,
    camera_settings: CameraSettings | None = None, realtime: bool = False, chain: ChainModel | None = None,
    camera_latency_s: float = 0.0,
) -> Input:
    """Open SOURCE and its camera. ``frames`` keeps the first N frames (``live_frames`` for a live camera when
    ``frames`` is not given). The camera file is checked (its warnings are in ``notes``). The source is read on
    a thread of its own: every frame in order from files, the newest frame from a live camera. ``realtime``
    releases the frames of files and the simulator at the pace of their time stamps, as a camera would. With
    ``chain`` the simulator shows that chain of joints (``model`` is then its first joint).
    ``camera_latency_s``: a live camera's measured latency ('jointvision latency'): its frames' exposure times
    are their arrival less it."""
    files: list[Path] = []
    notes: list[str] = []
    check_fps(fps)
    known = None
    if spec.strip().lower() == "sim" and chain is not None:
        sim = sim or SimOptions()
        ids = (chain.joints[0].proximal_id, *(j.distal_id for j in chain.joints))
        check_hidden(sim.occlude, ids)
        src: FrameSource = SimChainSource(ids, sim.motion, sim.scene, sim.seed, sim.occlude)
        cam = load_camera(camera_path) if camera_path is not None else src.camera  # type: ignore[attr-defined]
    elif spec.strip().lower() == "sim":
        sim = sim or SimOptions()
        scene, pan = sim_scene(sim)
        check_hidden(sim.occlude, (model.proximal_id, model.distal_id, *sum(sim_link_markers(model), ())))
        src = SimSource(sim.motion, sim_axis(model), scene, sim.seed, sim.occlude, pan_mm_s=pan,
                        link_markers=sim_link_markers(model), tour=sim.tour,
                        ids=(model.proximal_id, model.distal_id))
        known = src.known_joint(model)
        cam = load_camera(camera_path) if camera_path is not None else src.camera  # type: ignore[attr-defined]
    else:
        check_source_found(spec)
        if camera_path is None:
            raise ConfigError("--camera is required for real images: give the camera's calibration file")
        cam = load_camera(camera_path)
        notes += [f"{camera_path}: {w}" for w in check_camera(cam)]
        src = open_source(spec, fps, camera_settings, camera_latency_s)
    if camera_path is not None:
        files.append(Path(camera_path))
    files += existing_files([model.dictionary])
    kinds = {SimSource: "sim", SimChainSource: "sim", CameraCapture: "camera", ImageFiles: "files"}
    kind = kinds.get(type(src), "video")
    granted = src.granted() if isinstance(src, CameraCapture) else {}
    if isinstance(src, ImageFiles):
        files += src.paths
    elif kind == "video":
        files.append(Path(spec))
    if frames is None and kind == "camera":
        frames = live_frames
    src = threaded(src)
    if realtime and kind != "camera":
        src = Paced(src)
    if frames is not None:
        src = FirstFrames(src, frames)
    return Input(src, cam, files, notes, kind, granted, known)


def existing_files(names: Iterable[str]) -> list[Path]:
    """Those of ``names`` that are files (a dictionary given as a file, not by name)."""
    found = []
    for n in names:
        try:
            if Path(n).is_file():
                found.append(Path(n))
        except (OSError, ValueError):
            pass
    return found
