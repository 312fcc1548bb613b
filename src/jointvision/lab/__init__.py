"""Lab runs: the protocols (discretized angles, sweeps, control plans), the rig (the devices a run uses), the
experiment runner and its session folder, and the closed-loop controller."""
