"""The simulated instrument: a ray-cast renderer with exact ground truth, and named scenes."""

#: the names of the simulated scenes (``sim.scenes.SCENES``), in order
SCENE_NAMES = ("near", "far", "hd", "webcam")
