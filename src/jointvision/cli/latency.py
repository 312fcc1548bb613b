"""'jointvision latency': a camera's delay from light to the host's time stamp, with the screen as the light."""


from pathlib import Path
from typing import Annotated

import typer

from .common import (
    AutofocusOpt,
    ExposureOpt,
    FourccOpt,
    OverwriteOpt,
    ResolutionOpt,
    camera_settings,
    cli_errors,
    err,
    out,
    progress_bar,
)


def register(app: typer.Typer) -> None:
    app.command("latency")(latency_cmd)


@cli_errors
def latency_cmd(
    source: Annotated[str, typer.Argument(help="Camera index (0), or 'sim': a simulated camera filming a "
                                          "simulated screen, with a known latency.")],
    out_path: Annotated[Path, typer.Option("--out", help="Result (TOML: latency_s and the delays' statistics); "
                                           "the per-flash table goes beside it as .csv.")] = Path("latency.toml"),
    flashes: Annotated[int, typer.Option("--flashes", help="How many times the screen flips (white, black, "
                                         "...).")] = 40,
    min_interval_s: Annotated[float, typer.Option("--min-interval-s", help="Shortest time between flips, "
                                                  "s.")] = 0.5,
    max_interval_s: Annotated[float, typer.Option("--max-interval-s", help="Longest time between flips, s.")] = 0.9,
    display_latency_s: Annotated[float, typer.Option(
        "--display-latency-s", help="The screen's own delay from the page's frame to light (its refresh and "
        "input lag), s, subtracted when known; 0 leaves it in the result.")] = 0.0,
    host: Annotated[str, typer.Option("--host", help="Address the flashing page is served on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="Port of the flashing page (0: a free one).",
                                      min=0, max=65535)] = 8770,
    resolution: ResolutionOpt = None,
    fourcc: FourccOpt = None,
    exposure: ExposureOpt = None,
    autofocus: AutofocusOpt = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed of the flips' intervals (and of the simulator).",
                                      min=0, max=2**32 - 1)] = 0,
    sim_camera_latency_s: Annotated[float, typer.Option(
        "--sim-camera-latency-s", help="sim: the simulated camera's latency, s.")] = 0.08,
    sim_fps: Annotated[float, typer.Option("--sim-fps", help="sim: the simulated camera's frame rate, "
                                           "frames/s.")] = 30.0,
    sim_exposure_s: Annotated[float | None, typer.Option(
        "--sim-exposure-s", help="sim: the simulated camera's exposure, s (default half the frame period).")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Measure a camera's latency, from light to the host's time stamp: a page served here flashes the screen
    white and black at random moments, the camera films it, and each flash's delay is the moment the frames'
    brightness crossed midway less the moment the page showed it. The result (latency_s, the delays' spread)
    goes to --out; give it to 'track' and 'experiment' so that their time stamps are the moments of exposure.
    Open the page on this computer's screen (its times are this computer's clock)."""
    from ..app import latency as latency_app

    settings = latency_app.LatencySettings(flashes, min_interval_s, max_interval_s, display_latency_s, seed,
                                           sim_camera_latency_s, sim_fps, sim_exposure_s)
    cam = camera_settings(resolution, fourcc, exposure, autofocus)
    with progress_bar("flashes", flashes) as update:
        run = latency_app.measure(source, out_path, settings, cam, host, port, overwrite,
                                  say=lambda m: err.print(m), progress=lambda done, total: update(done, ""))
    r = run.result
    ms = 1e3
    out.print(f"{run.source}: latency {run.camera_latency_s * ms:.1f} ms +- {r.uncertainty_s * ms:.1f} ms (light to "
              f"host time stamp, mid-exposure of the middle row), from {r.flashes} flashes "
              f"({r.missed} missed, {r.outliers} off by more than a frame)")
    out.print(f"delays: median {r.median_delay_s * ms:.1f} ms, quartiles {r.p25_delay_s * ms:.1f}-"
              f"{r.p75_delay_s * ms:.1f} ms, range {r.min_delay_s * ms:.1f}-{r.max_delay_s * ms:.1f} ms; to bright "
              f"{r.rise_s * ms:.1f} ms, to dark {r.fall_s * ms:.1f} ms; frame period {r.frame_period_s * ms:.1f} ms")
    if display_latency_s == 0 and run.truth_s is None:
        out.print("the screen's own delay (one or two refreshes and its input lag, often 10-40 ms) is included: "
                  "give --display-latency-s where it is known")
    if run.truth_s is not None:
        out.print(f"true latency {run.truth_s * ms:.1f} ms: error {(run.camera_latency_s - run.truth_s) * ms:+.2f} ms")
    out.print("wrote " + ", ".join(str(p) for p in run.files))
