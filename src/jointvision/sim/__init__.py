"""The simulated instrument: a ray-cast renderer with exact ground truth, and named scenes."""
