"""Frames in (sources) and results out (sinks)."""
