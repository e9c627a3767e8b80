"""``ask4help migrate``: convert files an older ask4help wrote into the current format, in place."""

from __future__ import annotations

from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import path_arg


@app.command("migrate")
def migrate_cmd(
    paths: list[Path] = typer.Argument(
        ...,
        parser=path_arg,
        help="Checkpoints (.safetensors), run directories, "
        "sweep outputs (results.json or its directory) or .calibration.json files.",
    ),
    check: bool = typer.Option(
        False, "--check", help="Only say what would change; write nothing (exit code 1 when a file would change)."
    ),
    backup: bool = typer.Option(False, "--backup", help="Keep each changed file's old content as FILE.bak."),
) -> None:
    """Rewrite files an older ask4help wrote into what the current writers produce (atomically, the
    tensors byte-identical); a current file is left as it is. Every path is read before any is written."""
    from ask4help.evaluation.migrate import apply, as_changes, describe

    changes = as_changes(paths)
    if not check:
        apply(changes, backup=backup)
    for c in changes:
        typer.echo(describe(c, check))
    if check and not all(c.current for c in changes):
        raise typer.Exit(1)
