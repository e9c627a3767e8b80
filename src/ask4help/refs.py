"""``module:attribute`` references: how a user names their own task, agent or expert on the command line."""

from __future__ import annotations

import importlib
import sys
from typing import Any

from ask4help.errors import Ask4HelpError


def import_ref(ref: str, what: str) -> Any:
    """The object ``module:attribute`` names (``what``: the flag, for the one-line error). Whether
    a function found there is called is the caller's choice."""
    module_name, _, attr = ref.partition(":")
    if not module_name or not attr:
        raise Ask4HelpError(f"{what} {ref!r}: expected module:attribute")
    if "" not in sys.path:  # the current directory, as `python -m` would have it
        sys.path.insert(0, "")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise Ask4HelpError(f"{what} {ref!r}: cannot import module {module_name!r} ({e})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise Ask4HelpError(f"{what} {ref!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


__all__ = ["import_ref"]
