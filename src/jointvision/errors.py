"""The package's error tree; the CLI turns each into a one-line message and exit code 2."""


class JointVisionError(Exception):
    """Base of every error the package raises on purpose."""


class ConfigError(JointVisionError):
    """A configuration value, joint file or command-line option is invalid."""


class CalibrationError(JointVisionError):
    """A camera calibration file is missing, unreadable or implausible."""


class SourceError(JointVisionError):
    """A frame source (camera, video, images) cannot be opened or read."""


class DeviceError(JointVisionError):
    """A hardware device failed."""
