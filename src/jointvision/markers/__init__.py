"""Markers: dictionaries, detection with sub-pixel edge-line corners, and per-marker planar poses."""

#: the dictionary of the instrument's markers unless told otherwise (an OpenCV predefined name)
DEFAULT_DICTIONARY = "DICT_4X4_50"
