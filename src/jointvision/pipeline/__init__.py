"""The pipeline: frames tracked into estimates and rows (``track``), and the joint's set-up measured over
tracked frames (``setup``: the zero offset, the hinge, the links' further markers)."""
