"""The package's error tree; the CLI turns each into a one-line message and exit code 2.

    JointVisionError
      ConfigError        an input is wrong: a file, a field of a file, an option
      MeasurementError   a measurement cannot be made from the data given
        CalibrationError   a camera calibration cannot be made from the views
      SourceError        a frame source (camera, video, images) cannot be opened
      DeviceError        a hardware device failed
"""


class JointVisionError(Exception):
    """Base of every error the package raises on purpose."""


class ConfigError(JointVisionError):
    """A configuration value, file, field of a file or command-line option is invalid."""


class MeasurementError(JointVisionError):
    """A measurement cannot be made from the data given (no frame shows the markers, the joint did not move)."""


class CalibrationError(MeasurementError):
    """A camera calibration cannot be made from the views given."""


class SourceError(JointVisionError):
    """A frame source (camera, video, images) cannot be opened or read."""


class DeviceError(JointVisionError):
    """A hardware device failed."""
