"""The camera: its model, its files, its calibration from a board, and plausibility checks."""

from jointvision.camera.io import load_camera, write_opencv_yaml, write_ros_yaml
from jointvision.camera.model import CameraModel, reference_camera

__all__ = ["CameraModel", "load_camera", "reference_camera", "write_opencv_yaml", "write_ros_yaml"]
