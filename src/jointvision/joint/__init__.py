"""The joint: its model and file, the status of a frame, the hinge-constrained estimator, and its set-up
(zero offset and hinge, in ``joint.setup``)."""

from jointvision.joint.estimator import EstimatorSettings, JointEstimate, JointEstimator
from jointvision.joint.model import JointModel, load_joint, save_joint
from jointvision.joint.status import ANGLE_STATUSES, Status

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
