"""Validation: errors against a reference (EM sensor, kinematic model, drawn lines), their statistics, the
lab runs' analyses and their reports."""
