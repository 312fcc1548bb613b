"""The joint: its model and file, the status of a frame, the hinge-constrained estimator, and its set-up
(zero offset and hinge, in ``joint.setup``)."""

from .estimator import EstimatorSettings, JointEstimate, JointEstimator
from .model import JointModel, load_joint, save_joint
from .status import ANGLE_STATUSES, Status

__all__ = [
    "ANGLE_STATUSES",
    "EstimatorSettings",
    "JointEstimate",
    "JointEstimator",
    "JointModel",
    "Status",
    "load_joint",
    "save_joint",
]
