"""The tendon-driven joint: the derived kinematic model (``model``), the calibrated linear model (``fit``) and
the actuation map (``actuation``)."""
