"""Command-line interface: each command parses its options, calls one workflow and prints. Errors in the input
become one line and exit code 2 (usage errors included), never a traceback."""


import inspect
import sys
from typing import Annotated

import typer

from .. import __version__
from . import batch, bench, camera, control, joint, lab, latency, plan
from .common import err, one_line, out

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Measure the joint angle of a tendon-driven instrument from two ArUco markers in camera images.",
)


def _version(value: bool) -> None:
    if value:
        out.print(f"jointvision {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Measure the joint angle of a tendon-driven instrument from two ArUco markers in camera images."""


joint.register(app)
camera.register(app)
lab.register(app)
control.register(app)
bench.register(app)
batch.register(app)
plan.register(app)
latency.register(app)


def _reflow_help(t: typer.Typer) -> None:
    """Every command's help with its paragraphs' lines joined: Typer's rich help keeps the docstrings' line
    breaks after the first paragraph, which then wrap raggedly at the terminal's width."""
    for c in t.registered_commands:
        doc = inspect.cleandoc(c.help or (c.callback.__doc__ if c.callback else "") or "")
        c.help = "\n\n".join(" ".join(p.split()) for p in doc.split("\n\n"))
    for g in t.registered_groups:
        if g.typer_instance is not None:
            _reflow_help(g.typer_instance)


_reflow_help(app)


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns (and exits with) the exit code."""
    try:
        code = app(args=argv, prog_name="jointvision", standalone_mode=False)
    except typer.TyperException as exc:  # bad or missing options: one line, with where to look
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError":  # a group called alone: its help
            out.print(exc.format_message())
            code = 0
        else:
            cmd = ctx.command_path if ctx is not None else "jointvision"
            message = one_line(" ".join(exc.format_message().split()))
            err.print(f"error: {message} (see '{cmd} --help')")
            code = getattr(exc, "exit_code", 2)
    except (typer.Abort, KeyboardInterrupt):
        err.print("interrupted")
        code = 130
    except BrokenPipeError:  # e.g. piped into head
        sys.stderr.close()
        code = 0
    code = code if isinstance(code, int) else 0
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
