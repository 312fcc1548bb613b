"""Markers: dictionaries, detection with sub-pixel edge-line corners, and per-marker planar poses."""
