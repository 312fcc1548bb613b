"""'zero', 'hinge' and 'learn-markers': the joint's set-up measured on SOURCE and written to the joint file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..files import Outputs
from ..io.frame import Frame
from ..joint.markerset import MarkerSetCalibration
from ..joint.model import JointModel, save_joint
from ..joint.setup import HingeCalibration, ZeroResult
from ..pipeline.setup import hinge_model, learn_markers_model, zero_model
from .inputs import Input


def zero(
    inp: Input, model: JointModel, out_path: Path, joint_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, ZeroResult]:
    """'jointvision zero': measure the zero offset and write the joint file."""
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(out_path, in_place=joint_path is not None and Path(out_path) == Path(joint_path))
    outputs.check()
    try:
        model, res = zero_model(model, inp.camera, inp.source, on_frame)
    finally:
        inp.source.close()
    save_joint(model, out_path)
    return model, res


def hinge(
    inp: Input, model: JointModel, joint_path: Path, out_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, HingeCalibration, Path]:
    """'jointvision hinge': measure the hinge axis and locate the hinge, and update the joint file (or write
    ``out_path``)."""
    return update_joint_file(inp, joint_path, out_path, overwrite,
                              lambda: hinge_model(model, inp.camera, inp.source, on_frame))


def learn_markers(
    inp: Input, model: JointModel, joint_path: Path, out_path: Path | None = None, relearn: bool = False,
    overwrite: bool = False, on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, MarkerSetCalibration, Path]:
    """'jointvision learn-markers': learn the links' further markers' poses and update the joint file (or write
    ``out_path``)."""
    return update_joint_file(inp, joint_path, out_path, overwrite,
                              lambda: learn_markers_model(model, inp.camera, inp.source, relearn, on_frame))


def update_joint_file(inp: Input, joint_path: Path, out_path: Path | None, overwrite: bool,
                       measure: Callable[[], tuple[JointModel, Any]]) -> tuple[JointModel, Any, Path]:
    """Measure on the input and write the joint file ``out_path`` (default: update ``joint_path``)."""
    target = Path(out_path or joint_path)
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(target, in_place=target == Path(joint_path))
    outputs.check()
    try:
        model, res = measure()
    finally:
        inp.source.close()
    save_joint(model, target)
    return model, res, target
