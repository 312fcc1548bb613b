"""The camera: its model (``model``), its files (``io``), its calibration from a board (``calibration``,
``board``), and plausibility checks (``checks``)."""
