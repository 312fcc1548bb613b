"""Live outputs of 'track': the web view, the stream for controllers (ZeroMQ, UDP) and the robotics logs (MCAP,
ROS 2 bag).

Every sink here takes ``put(frame, estimate, row)`` on the estimator's thread and returns at once: what can block
(a socket, a disk, an encoder) sits behind a bounded queue or a latest-only slot on a thread of its own, and what
does not fit is dropped and counted (``SinkStats``). The third-party parts are the extra ``jointvision[live]``,
imported only when a sink that needs them is opened.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ..errors import ConfigError

EXTRA = "live"


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` for ``what``, or a ConfigError naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(f"{what} needs the optional package {module.split('.')[0]!r}: "
                          f"pip install 'jointvision[{EXTRA}]'") from None


#: the modules each live output needs (all in the extra)
NEEDS: dict[str, tuple[str, ...]] = {
    "--publish": ("zmq",),
    "--mcap": ("mcap.writer", "mcap_protobuf", "foxglove_schemas_protobuf", "rosbags.typesys"),
    "--rosbag": ("rosbags.rosbag2", "rosbags.typesys"),
    "--foxglove": ("foxglove", "mcap.writer", "mcap_protobuf", "foxglove_schemas_protobuf", "rosbags.typesys"),
    "--igtl": ("pyigtl",),
}


def check_extras(options: list[str]) -> None:
    """ConfigError naming the first of ``options`` (``--mcap``, ...) whose modules are missing: checked for all of
    them before any output is opened, so that none is begun (an empty MCAP) for a run that cannot start."""
    for option in options:
        for module in NEEDS.get(option, ()):
            require(module, option)
