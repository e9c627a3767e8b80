"""What the commands print: rich tables readable when stdout is not a terminal, and ``--json`` /
``--json-out FILE`` objects that nothing else printed during the run can break.

- :func:`table_console`: the console the tables go to; on a pipe or a file it is wide enough that
  no header is cut (rich's 80 columns would write ``expert…``); tables keep their own width.
- :func:`json_command`: wraps a command with ``as_json`` and ``json_out`` parameters. With
  ``--json``, whatever the run prints to stdout (a third-party env's ``print``, a C library writing
  to file descriptor 1) goes to stderr instead, and the object :func:`emit_json` was given is
  written to stdout alone once the command is done. ``--json-out FILE`` is checked before the work
  and written atomically.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
from pathlib import Path

WIDE = 1000  # columns of a table console that is not a terminal: a table is as wide as it needs

_PENDING: list[str] = []  # the JSON text of the running --json command, written when it is done


def table_console():
    """The rich console for stdout's tables: the terminal's width, else :data:`WIDE`."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=WIDE)


def json_option():
    import typer

    return typer.Option(False, "--json", help="Print one JSON object (alone on stdout) instead of a table.")


def json_out_option():
    import typer

    from ask4help.cli.common import path_arg

    return typer.Option(None, "--json-out", parser=path_arg, help="Also write that JSON object to FILE (atomically).")


def emit_json(obj, as_json: bool, json_out: Path | None) -> None:
    """The command's JSON object: into ``json_out`` (atomically) now, onto stdout (with ``as_json``)
    once the command is done, after anything the run printed went to stderr."""
    text = json.dumps(obj)
    if json_out is not None:
        from ask4help.outputs import write_text_atomic

        write_text_atomic(json_out, text + "\n")
    if as_json:
        _PENDING.append(text)


@contextlib.contextmanager
def _stdout_to_stderr():
    """Python's ``sys.stdout`` and, where it is the process's own, file descriptor 1 sent to stderr."""
    sys.stdout.flush()
    saved = None
    if sys.stdout is sys.__stdout__:
        try:
            fd = sys.stdout.fileno()
            saved = os.dup(fd)
            sys.stderr.flush()
            os.dup2(sys.stderr.fileno(), fd)
        except (OSError, ValueError, AttributeError):  # no real descriptor (an embedding, a test's capture)
            saved = None
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stderr.flush()
        if saved is not None:
            os.dup2(saved, sys.__stdout__.fileno())
            os.close(saved)


def json_command(fn):
    """Decorate a command taking ``as_json`` and ``json_out`` (see the module docstring)."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        json_out = kwargs.get("json_out")
        if json_out is not None:
            from ask4help.outputs import check_output_file

            check_output_file(json_out, "--json-out")  # before the work
        if not kwargs.get("as_json"):
            return fn(*args, **kwargs)
        del _PENDING[:]
        try:
            with _stdout_to_stderr():
                return fn(*args, **kwargs)
        finally:  # also when the command exits early with its object (evaluate --alarm)
            for text in _PENDING:
                sys.stdout.write(text + "\n")
            sys.stdout.flush()
            del _PENDING[:]

    return run


__all__ = ["WIDE", "emit_json", "json_command", "json_option", "json_out_option", "table_console"]
