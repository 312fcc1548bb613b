"""Start-up: the time of 'jointvision --help', '--version' and every 'COMMAND --help' next to the time of
'python -c "import typer"' on the same machine (the target: within 2x), the median of --repeats runs each,
the runs of the commands interleaved with the reference's.

    python benchmarks/startup.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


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
    print(f"{'command':<36} {'median s':>9} {'typer s':>8} {'ratio':>6}")
    worst = 0.0
    for c in commands:
        ts, refs = [], []
        for _ in range(args.repeats):
            refs.append(_time(ref_cmd))
            ts.append(_time([sys.executable, "-m", "jointvision", *c]))
        t, ref = statistics.median(ts), statistics.median(refs)
        worst = max(worst, t / ref)
        print(f"{' '.join(c):<36} {t:9.3f} {ref:8.3f} {t / ref:6.2f}")
    print(f"largest ratio: {worst:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
