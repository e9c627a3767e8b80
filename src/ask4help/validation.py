"""Validation of everything read from a file (checkpoint metadata, run configs, calibration,
sweep results), with pydantic.

Each file format's schema is a typed dataclass or pydantic model (the config dataclasses of
``config.py`` carry their ranges as ``Annotated[..., Field(...)]``); :func:`parse` checks data
against it in pydantic's strict JSON mode (no ``"5"`` for 5, no ``true`` for 1) and turns the
first problem into ONE line that names the file and the field, e.g.::

    checkpoint runs/a/model.safetensors: model_config.help_setup.policy.gru_size: Input should be
    greater than 0 (found -5)
"""

from __future__ import annotations

import json
from functools import cache
from typing import Any, TypeVar

from pydantic import TypeAdapter, ValidationError

from ask4help.errors import Ask4HelpError

T = TypeVar("T")


@cache
def _adapter(schema: Any) -> TypeAdapter:
    return TypeAdapter(schema)


def _shown(value: Any, limit: int = 60) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe_error(e: ValidationError, prefix: str = "") -> str:
    """The first error of a pydantic ValidationError as ``prefix.field.path: message (found value)``."""
    err = e.errors()[0]
    loc = ".".join([prefix] * bool(prefix) + [str(p) for p in err.get("loc", ())]) or "value"
    msg = err.get("msg", "invalid")
    if "input" in err and err.get("type") != "missing":
        msg += f" (found {_shown(err['input'])})"
    more = len(e.errors()) - 1
    return f"{loc}: {msg}" + (f"; and {more} more problem(s)" if more > 0 else "")


def parse(schema: type[T] | Any, data: Any, where: str, error: type[Exception] = Ask4HelpError, field: str = "") -> T:
    """``data`` (parsed JSON) validated against ``schema``; a one-line ``error`` naming ``where``
    (e.g. ``"calibration file x.json"``) and the first bad field (under ``field``, the path of
    ``data`` in its file, e.g. ``"extra"``) otherwise."""
    try:
        text = json.dumps(data)  # NaN / Inf as JSON's NaN / Infinity tokens, which pydantic reads
    except (TypeError, ValueError) as e:
        raise error(f"{where}: not JSON data ({e})") from None
    try:
        return _adapter(schema).validate_json(text, strict=True)
    except ValidationError as e:
        raise error(f"{where}: {describe_error(e, field)}") from None


def stat_regular_file(path, where: str, error: type[Exception] = Ask4HelpError, what: str = "a file"):
    """``os.stat`` of ``path`` when it is a regular file; a one-line ``error`` when it is missing,
    unreadable, a directory, or anything else (a FIFO or a device would block a reader)."""
    import os
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{where}: not found") from None
    except OSError as e:
        raise error(f"{where}: cannot be read ({e.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{where}: is a directory, expected {what}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{where}: not a regular file (expected {what})")
    return st


def read_json_file(path, where: str, error: type[Exception] = Ask4HelpError) -> Any:
    """The parsed JSON of a regular file, or a one-line ``error`` (missing, not a regular file,
    unreadable, not JSON)."""
    from pathlib import Path

    path = Path(path)
    stat_regular_file(path, where, error, "a JSON file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{where}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{where}: not valid JSON ({e.msg} at line {e.lineno})") from None


__all__ = ["describe_error", "parse", "read_json_file", "stat_regular_file"]
