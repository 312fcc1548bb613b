"""The simulated rig of lab runs: the rendered camera, the simulated EM sensor and servos, a plant whose
geometry differs from the derived model, and the joint's set-up measured on it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..devices.clock import HostClock, ManualClock
from ..errors import ConfigError
from ..joint.model import JointModel, save_joint
from ..lab.rig import LabOptions, Rig
from ..pipeline.setup import calibrate_joint
from ..tendon.fit import load_calibrated
from ..tendon.model import save_tendon_joint
from .lab import SIDE_SIZE, SimView, side_view, sim_lab
from .render import Imaging


def sim_rig(out_dir: Path | None, opts: LabOptions) -> Rig:

    clock = ManualClock() if opts.simulated_time else HostClock()
    w, h = opts.sim_resolution

    # the markers as large in the image (about 55 px) at any resolution
    view = SimView(w, h, 120.0 * w / 640.0, Imaging(blur_px=0.6, noise_sigma=2.0, supersample=opts.sim_supersample))
    options = {**opts.sim_plant, **opts.sim_faults}
    dropouts = (*opts.sim_plant.get("dropouts_s", ()), *opts.sim_faults.get("dropouts_s", ()))
    if dropouts:
        options["dropouts_s"] = tuple(dropouts)
    lab = sim_lab(clock.now, clock.sleep, view, opts.sim_fps, seed=opts.seed, virtual=opts.simulated_time,
                  known_latency_s=opts.camera_latency_s, **options)
    zero_frames = [lab.camera.read() for _ in range(8)]
    model = calibrate_joint(JointModel(axis=tuple(lab.camera.geometry.hinge_axis)), lab.camera.camera,
                            zero_frames).model
    if out_dir is not None:
        save_joint(model, out_dir / "joint.toml")
        save_tendon_joint(lab.derived, out_dir / "tendon.toml")
    describe = {"camera": {"kind": "simulated", "resolution": [w, h], "fps": lab.camera.fps,
                           "latency_s": opts.camera_latency_s, "true_latency_s": lab.camera.latency_s},
                "servos": {"kind": "simulated", "velocity_deg_s": lab.servos.velocity_deg_s},
                "tracker": ({"kind": "simulated", "rate_hz": lab.tracker.rate_hz, "noise_deg": lab.tracker.noise_deg,
                             "true_latency_s": lab.em_latency_s} if opts.em else {"kind": "none"}),
                "plant": {"l1_mm": lab.plant.built.geometry.l1_mm, "l2_mm": lab.plant.built.geometry.l2_mm,
                          "diameter_mm": lab.plant.built.geometry.diameter_mm,
                          "moment_arm1_mm": lab.plant.built.motor1.moment_arm_mm,
                          "moment_arm2_mm": lab.plant.built.motor2.moment_arm_mm, "play_deg": lab.plant.play_deg}}
    describe["plant"].update({k: v for k, v in opts.sim_plant.items() if k != "dropouts_s"})
    describe["clock"] = "simulated time" if opts.simulated_time else "host monotonic"
    files = {"camera": "simulated", "joint": "joint.toml", "tendon": "tendon.toml"}
    calibrated = None
    if opts.calibrated is not None:
        calibrated = load_calibrated(opts.calibrated)
        files["calibrated"] = str(opts.calibrated)
    tracker = lab.tracker if opts.em else None
    side = None
    if opts.side_camera is not None:
        if opts.side_camera != "sim":
            raise ConfigError(f"--side-camera {opts.side_camera!r} with --sim: give 'sim' (a rendered side view)")
        rng = np.random.default_rng(opts.seed + 7)
        describe["side_camera"] = {"kind": "simulated", "size": list(SIDE_SIZE)}

        def side() -> np.ndarray:
            return side_view(lab.plant.angle_deg(clock.now()), rng)

    return Rig(clock, lab.servos, iter(lab.camera), tracker, lab.derived, model, lab.camera.camera, calibrated,
               describe, files, ["true_angle_deg"] + (["arrival_time_s"] if opts.camera_latency_s else []),
               next_frame_s=lab.camera.next_frame_s,
               next_capture_s=lab.camera.next_capture_s if opts.simulated_time else None,
               capture=lab.camera.capture if opts.simulated_time else None, stop=opts.stop,
               em_tools=opts.em_tools, side_view=side)


#: the simulated plant of 'jointvision control --sim': servos of 300 deg/s with a 0.1 deg dead band, tendons that
#: stretch 3 % under the bend's load and settle in 40 ms, 0.5 deg of backlash at each servo horn, the pin's
#: 0.6 deg friction play (the lab runs' plant), a camera delivering its frames 30 ms after capture
CONTROL_SIM_PLANT: dict[str, Any] = {"servo_velocity_deg_s": 300.0, "dead_band_deg": 0.1, "compliance": 0.03,
                                     "tau_s": 0.04, "backlash_deg": 0.5, "latency_s": 0.03}
