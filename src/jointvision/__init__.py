"""jointvision: the joint angle of a tendon-driven instrument from two ArUco markers."""

__version__ = "0.1.0"
