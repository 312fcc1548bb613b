"""The batch command: many recordings tracked with one command, on every core or on a Dask cluster."""


from pathlib import Path
from typing import Annotated

import typer

from .common import (
    AxisOpt,
    DictOpt,
    DistOpt,
    FpsOpt,
    PlatformOpt,
    ProxOpt,
    SizeOpt,
    cli_errors,
    err,
    one_line,
    out,
    progress_bar,
)


def register(app: typer.Typer) -> None:
    app.command("batch")(batch_cmd)


@cli_errors
def batch_cmd(
    spec: Annotated[Path, typer.Argument(
        metavar="MANIFEST|FOLDER",
        help="Manifest (CSV or TOML: source, camera, joint, optional name and track options per row), or a folder "
             "whose every video and image folder is a recording.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Results' folder: NAME.csv per recording and summary.csv.")],
    camera: Annotated[Path | None, typer.Option(
        "--camera", help="Camera file for every recording (a manifest's empty camera cells; required with a "
                         "folder).")] = None,
    joint: Annotated[Path | None, typer.Option(
        "--joint", help="Joint file for every recording (a manifest's empty joint cells).")] = None,
    dictionary: DictOpt = None,
    proximal_id: ProxOpt = None,
    distal_id: DistOpt = None,
    marker_mm: SizeOpt = None,
    platform_mm: PlatformOpt = None,
    axis: AxisOpt = None,
    fps: FpsOpt = None,
    frames: Annotated[int | None, typer.Option("--frames", help="Track only the first N frames of each recording.",
                                               min=1)] = None,
    angle_filter: Annotated[str | None, typer.Option(
        "--filter", help="Filter the angle over time: kalman, one-euro or none (default none).")] = None,
    jobs: Annotated[int | None, typer.Option(
        "--jobs", "-j", help="Recordings tracked at once (default: one per core; 1: one after the other).",
        min=1)] = None,
    dask: Annotated[str | None, typer.Option(
        "--dask", help="Run on the Dask cluster at ADDRESS (tcp://host:8786), or 'local' for a LocalCluster of "
                       "--jobs workers (needs the extra: pip install 'jointvision\\[cluster]').")] = None,
    content_hash: Annotated[bool, typer.Option(
        "--content-hash", help="Tell changed sources by their content's hash (default: size and modification "
                               "time).")] = False,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Write into a folder that holds files named as the results which no batch wrote.")] = False,
) -> None:
    """Track every recording of a manifest or a folder: RESULTS/NAME.csv as 'track' writes it and a row per
    recording in RESULTS/summary.csv. Options given here apply to every row that does not set them (with a
    manifest, --camera and --joint fill empty cells). A re-run skips the recordings whose inputs are unchanged.
    Exit code 1 when a recording failed (its error is in the summary), 2 for bad input."""
    from ..app import batch as batch_workflow

    defaults = batch_workflow.TrackOptions(dictionary, proximal_id, distal_id, marker_mm, platform_mm, axis, fps,
                                           angle_filter, frames)
    with progress_bar("batch", None) as update:
        res = batch_workflow.batch(spec, out_dir, camera, joint, defaults, jobs, dask, overwrite, content_hash,
                                   lambda done, total, info: update(done, info, total))
    for r in res.results:
        if r.state == "failed":
            err.print(f"failed: {r.name}: {one_line(r.error)}")
    rate = res.frames_tracked / res.elapsed_s if res.elapsed_s > 0 else float("nan")
    out.print(f"{len(res.results)} recordings: {res.count('done')} tracked, {res.count('unchanged')} unchanged, "
              f"{res.count('failed')} failed; {res.frames_tracked} frames in {res.elapsed_s:.1f} s ({rate:.1f} fps, "
              f"{res.backend}) -> {res.summary_path}")
    if res.count("failed"):
        raise typer.Exit(1)
