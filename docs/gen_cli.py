"""Write the CLI reference (reference/cli.md) at build time from the Typer app, so that the pages and
``jointvision --help`` cannot disagree. Run by mkdocs-gen-files (mkdocs.yml: plugins.gen-files.scripts)."""

from __future__ import annotations

import inspect

import mkdocs_gen_files
import typer

from jointvision.cli import app

ROOT = "jointvision"


def _escape(text: str) -> str:
    """Text for a Markdown table cell: no pipes, no line breaks."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _help(cmd: object) -> str:
    return inspect.cleandoc(getattr(cmd, "help", None) or "")


def _is_argument(param: object) -> bool:
    return getattr(param, "param_type_name", "") == "argument"


def _subcommands(cmd: object) -> dict:
    """A group's commands ({} for a command); duck-typed, so that click's and Typer's own classes both work."""
    commands = getattr(cmd, "commands", None)
    return commands if isinstance(commands, dict) else {}


def _type_name(param: object, ctx: object) -> str:
    if getattr(param, "is_flag", False) and not _is_argument(param):
        return "flag"
    choices = getattr(getattr(param, "type", None), "choices", None)
    if choices:
        return " \\| ".join(f"`{c}`" for c in choices)
    try:
        name = param.display_type(ctx)  # Typer's parameters
    except (AttributeError, TypeError):
        name = getattr(getattr(param, "type", None), "name", "")
    return _escape(str(name or "").strip("<>").lower())


def _default(param: object) -> str:
    if getattr(param, "required", False):
        return "required"
    if _is_argument(param):
        return ""
    d = getattr(param, "default", None)
    if d is None or d == () or callable(d):
        return ""
    if isinstance(d, bool):
        secondary = getattr(param, "secondary_opts", None)
        if secondary:
            return f"`{param.opts[0] if d else secondary[0]}`"
        return "on" if d else "off"
    if isinstance(d, list | tuple):
        d = ", ".join(str(v) for v in d)
    return f"`{_escape(d)}`"


def _opts(param: object) -> str:
    if _is_argument(param):
        return f"`{param.name.upper()}`"
    names = [*param.opts, *getattr(param, "secondary_opts", [])]
    return " / ".join(f"`{n}`" for n in names)


def _context(cmd: object, path: str) -> object:
    try:
        return cmd.make_context(path, [], resilient_parsing=True)
    except Exception:  # only the type names need it
        return None


def _usage(cmd: object, path: str) -> str:
    args = [p.name.upper() + ("..." if getattr(p, "nargs", 1) == -1 else "") for p in cmd.params
            if _is_argument(p)]
    return " ".join([path, "[OPTIONS]", *args])


def _command(fh: object, cmd: object, path: str, level: int) -> None:
    print(f"{'#' * level} `{path}`\n", file=fh)
    help_text = _help(cmd)
    if help_text:
        print(help_text + "\n", file=fh)
    subs = _subcommands(cmd)
    if subs:
        for name, sub in sorted(subs.items()):
            if not getattr(sub, "hidden", False):
                _command(fh, sub, f"{path} {name}", level + 1)
        return
    print(f"```\n{_usage(cmd, path)}\n```\n", file=fh)
    params = [p for p in cmd.params if not getattr(p, "hidden", False)]
    if params:
        ctx = _context(cmd, path)
        print("| argument / option | type | default | help |", file=fh)
        print("|---|---|---|---|", file=fh)
        for p in params:
            print(f"| {_opts(p)} | {_type_name(p, ctx)} | {_default(p)} | {_escape(getattr(p, 'help', '') or '')} |",
                  file=fh)
        print("", file=fh)


def main() -> None:
    root = typer.main.get_command(app)
    with mkdocs_gen_files.open("reference/cli.md", "w") as fh:
        print("# CLI reference\n", file=fh)
        print("Generated from the command-line application itself when the manual is built: every command, its "
              "arguments and options, their types, defaults and help are what `jointvision COMMAND --help` "
              "prints. The [commands page](../commands.md) explains what each command is for.\n", file=fh)
        print(_help(root) + "\n", file=fh)
        names = sorted(_subcommands(root))
        print("Commands: " + ", ".join(f"[`{n}`](#{_anchor(n)})" for n in names) + ".\n", file=fh)
        for name in names:
            sub = _subcommands(root)[name]
            if not getattr(sub, "hidden", False):
                _command(fh, sub, f"{ROOT} {name}", 2)
    mkdocs_gen_files.set_edit_path("reference/cli.md", "gen_cli.py")


def _anchor(name: str) -> str:
    """The heading id that the toc extension gives '`jointvision NAME`'."""
    return f"{ROOT}-{name}".lower()


main()
