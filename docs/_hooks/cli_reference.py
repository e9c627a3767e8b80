"""MkDocs hook: the CLI reference page is generated from the typer app at build time.

A page containing the marker ``<!-- ask4help-cli-reference -->`` gets, in its place, one section per
``ask4help`` command (its help text, usage line and a table of its options) read from the same click
objects that ``ask4help CMD --help`` prints, so the docs and ``--help`` cannot disagree.
``cli_commands()`` is also what ``tests/test_docs.py`` reads to check the flags named in the docs.
"""

from __future__ import annotations

import sys
from pathlib import Path

MARKER = "<!-- ask4help-cli-reference -->"
_SRC = Path(__file__).resolve().parents[2] / "src"


def _root_command():
    if str(_SRC) not in sys.path:
        sys.path.insert(0, str(_SRC))
    import typer

    from ask4help.cli import app as app_module

    register = getattr(app_module, "_register", None)
    if register is not None:  # the commands add themselves to the app when their modules are imported
        register()
    return typer.main.get_command(app_module.app)


def cli_commands() -> dict[str, object]:
    """Every leaf command of ``ask4help`` by its full name (``"human serve"``), as a click command."""
    out: dict[str, object] = {}

    def walk(command, path: list[str]) -> None:
        subcommands = getattr(command, "commands", None)
        if subcommands:
            for name in sorted(subcommands):
                walk(subcommands[name], [*path, name])
        else:
            out[" ".join(path)] = command

    walk(_root_command(), [])
    return out


def command_flags(command) -> set[str]:
    """The option strings a command accepts (``--task``, ``--no-oracle``, ``--help``)."""
    flags = {"--help"}
    for param in command.params:
        flags.update(o for o in (*param.opts, *param.secondary_opts) if o.startswith("-"))
    return flags


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def render_reference() -> str:
    import typer

    root = _root_command()
    root_ctx = typer.Context(root, info_name="ask4help")
    parts: list[str] = []
    for name, command in cli_commands().items():
        ctx = typer.Context(command, info_name=name, parent=root_ctx)
        parts.append(f"## `ask4help {name}`\n")
        if command.help:
            parts.append(" ".join(command.help.split()) + "\n")
        parts.append(f"```text\n{command.get_usage(ctx)}\n```\n")
        rows = ["| option | description |", "|---|---|"]
        for param in command.params:
            record = param.get_help_record(ctx)
            if record is None:  # an argument: click has no help record for it
                rows.append(f"| `{param.human_readable_name}` (argument) | required: {param.required} |")
                continue
            opts, help_text = record
            rows.append(f"| `{_cell(opts)}` | {_cell(help_text)} |")
        parts.append("\n".join(rows) + "\n")
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs' hook signature)
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, render_reference())
