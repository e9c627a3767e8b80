"""What the current writers store, and what a file from an older ask4help lacks.

The writers store every field of a config or run value (``dataclasses.asdict``), so a stored value
that lacks a field was written by an older ask4help. The readers refuse it in one line naming
``ask4help migrate FILE`` (:func:`older_message`); :mod:`ask4help.evaluation.migrate` fills the absent fields
with the meaning the readers gave them before migration existed (:func:`completed`):

- ``model_config.help_setup`` of an Ask4Help policy: a loop without ``progress_obs`` /
  ``action_obs`` observed neither (``False``), rewards without ``scale_by_fail_cost`` were unscaled
  (``False``) (:data:`HELP_SETUP_ADDED`); any other absent field: its default.
- a stored run (``extra.run`` of a checkpoint, a run directory's ``config.json``, a sweep's
  ``results.json`` ``run``): an absent field takes its default (``engine`` ``"reference"``,
  ``feature_cache`` off: what runs recorded before they existed used), but a sweep without
  ``max_help_rule`` picked by the point estimate (``"estimate"``, :data:`RUN_ADDED`).
- a run directory's ``config.json`` without ``run.extra.run`` (written before runs were values):
  the run rebuilt from its ``ppo`` and metadata; a sweep's ``results.json`` without
  ``plot_metrics``: ``["spl"]`` (:mod:`ask4help.evaluation.migrate`).
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Mapping
from typing import Any

from ask4help.config import HelpSetup
from ask4help.errors import Ask4HelpError
from ask4help.runs import KINDS

# fields added to HelpSetup whose default is not what a file written before them meant
HELP_SETUP_ADDED: dict[str, Any] = {
    "loop.progress_obs": False,
    "loop.action_obs": False,
    "rewards.scale_by_fail_cost": False,
}
# fields a stored run gained whose absence means something other than their default: a sweep
# recorded before --max-help-rule existed picked its --max-help rows by the point estimate
RUN_ADDED: dict[str, Any] = {"sweep.max_help_rule": "estimate"}


@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def missing_fields(cls: type, data: Any, prefix: str = "") -> list[str]:
    """The fields (dotted, under ``prefix``) of the config dataclass ``cls`` that ``data`` (its
    ``asdict`` form, read from a file) lacks, nested dataclasses included; [] when ``data`` is not a
    dict (the reader's schema check names that)."""
    if not isinstance(data, Mapping):
        return []
    hints, out = _field_types(cls), []
    for f in dataclasses.fields(cls):
        if f.name not in data:
            out.append(prefix + f.name)
        elif dataclasses.is_dataclass(hints[f.name]):
            out += missing_fields(hints[f.name], data[f.name], f"{prefix}{f.name}.")
    return out


def completed(cls: type, data: Mapping, added: Mapping[str, Any] | None = None, prefix: str = "") -> dict:
    """``data`` with every absent field of ``cls`` filled: from ``added`` (dotted path -> the value
    a file without the field meant), else the field's default. A field without a default stays
    absent (the reader's schema check names it)."""
    added, hints, out = added or {}, _field_types(cls), dict(data)
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if f.name not in out:
            if path in added:
                out[f.name] = added[path]
            elif f.default is not dataclasses.MISSING:
                out[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                out[f.name] = f.default_factory()
            else:
                continue
            if dataclasses.is_dataclass(out[f.name]):
                out[f.name] = dataclasses.asdict(out[f.name])
        elif dataclasses.is_dataclass(hints[f.name]) and isinstance(out[f.name], Mapping):
            out[f.name] = completed(hints[f.name], out[f.name], added, path + ".")
    return out


def run_class(run: Any) -> type | None:
    """The run value class of a stored run dict (None when it names no known kind)."""
    return KINDS.get(run.get("kind")) if isinstance(run, Mapping) else None


def run_missing(run: Any, prefix: str = "run.") -> list[str]:
    """The fields a stored run dict lacks (dotted, under ``prefix``)."""
    cls = run_class(run)
    return [] if cls is None else missing_fields(cls, run, prefix)


def run_from_dict(data: Any, where: str, file: Any = None):
    """A run read back from its dict (one-line error naming the field when it does not fit; a run
    an older ask4help stored, lacking fields, names ``ask4help migrate file``)."""
    from ask4help.validation import parse

    if not isinstance(data, dict) or data.get("kind") not in KINDS:
        raise Ask4HelpError(f"{where}: run.kind must be one of {', '.join(KINDS)}")
    missing = run_missing(data)
    if missing:
        raise Ask4HelpError(older_message(where, missing, where if file is None else file))
    fields = {k: v for k, v in data.items() if k != "kind"}
    return parse(KINDS[data["kind"]], fields, where, Ask4HelpError, "run")


def older_parts(meta: Mapping) -> list[str]:
    """What a checkpoint's (or a run directory's) metadata lacks of the current format: the absent
    fields of ``model_config.help_setup`` and ``extra.run``; [] for a current one."""
    out: list[str] = []
    mc = meta.get("model_config")
    if isinstance(mc, Mapping) and meta.get("kind") == "ask4help-policy":
        out += missing_fields(HelpSetup, mc.get("help_setup"), "model_config.help_setup.")
    extra = meta.get("extra")
    if isinstance(extra, Mapping):
        out += run_missing(extra.get("run"), "extra.run.")
    return out


def older_message(where: str, parts: list[str], file: Any) -> str:
    """The one line for a file an older ask4help wrote: what it lacks and the command that converts it."""
    shown = ", ".join(parts[:4]) + (f" and {len(parts) - 4} more" if len(parts) > 4 else "")
    return (
        f"{where} was written by an older ask4help (expected every field of the current format; it lacks "
        f"{shown}); convert it with: ask4help migrate {file}"
    )


__all__ = [
    "HELP_SETUP_ADDED",
    "RUN_ADDED",
    "completed",
    "missing_fields",
    "older_message",
    "older_parts",
    "run_class",
    "run_from_dict",
    "run_missing",
]
