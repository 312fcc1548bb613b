"""Start-up: the time of 'jointvision --help', '--version' and every 'COMMAND --help' next to the time of
'python -c "import typer"' on the same machine (the target: within 2x), the median of --repeats runs each,
each run of a command beside a run of the reference; the reference's median is pooled over all its runs.

    python benchmarks/startup.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _time(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    import typer

    from jointvision.cli import app

    group = typer.main.get_command(app)
    commands = [["--help"], ["--version"]]
    for name, cmd in sorted(group.commands.items()):  # type: ignore[attr-defined]
        subs = getattr(cmd, "commands", None)
        if subs:
            commands += [[name, sub, "--help"] for sub in sorted(subs)]
        else:
            commands.append([name, "--help"])
    ref_cmd = [sys.executable, "-c", "import typer"]
    # the command users type: the console script beside this interpreter (else python -m jointvision)
    script = Path(sys.executable).with_name("jointvision")
    entry = [str(script)] if script.is_file() else [sys.executable, "-m", "jointvision"]
    times: dict[str, float] = {}
    refs: list[float] = []
    for c in commands:
        ts = []
        for _ in range(args.repeats):  # interleaved: the machine's load reaches both alike
            refs.append(_time(ref_cmd))
            ts.append(_time([*entry, *c]))
        times[" ".join(c)] = statistics.median(ts)
    ref = statistics.median(refs)  # pooled over every run: steadier than per command
    print(f"python -c 'import typer': median {ref:.3f} s over {len(refs)} runs")
    print(f"{'command':<36} {'median s':>9} {'ratio':>6}")
    for name, t in times.items():
        print(f"{name:<36} {t:9.3f} {t / ref:6.2f}")
    ratios = sorted(t / ref for t in times.values())
    print(f"ratio: median {statistics.median(ratios):.2f}, largest {ratios[-1]:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
