"""``ask4help migrate``: rewrite files an older ask4help wrote into what the current writers produce.

The readers refuse those files in one line naming ``ask4help migrate FILE`` (:mod:`ask4help.formats`
says what they lack and what an absent field meant). :func:`plan` works out each file's new
content without writing; :func:`apply` writes it atomically (a temporary file, then a rename),
keeping ``FILE.bak`` only when asked. A checkpoint's tensors are copied, never recomputed, and
compared byte for byte with the old file's before anything is written; only its metadata changes.
A current file is left as it is. Handled:

- a checkpoint (``.safetensors``): ``model_config.help_setup`` and ``extra.run`` completed;
- a run directory (``config.json`` and every checkpoint under it): ``run.extra.run`` rebuilt from
  ``ppo`` and the metadata where it is absent (the run resumes as before), the metadata completed;
- a sweep's ``results.json`` (or its directory): ``plot_metrics`` (``["spl"]``) and ``run``;
- a ``.calibration.json``: checked; nothing to migrate (its rows are measurements: a calibration
  without success counts or per-episode outcomes gets them only from ``ask4help calibrate``).
"""

from __future__ import annotations

import copy
import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ask4help.checkpoint import META_KEY, atomic_write_bytes, read_checkpoint_meta
from ask4help.config import AgentConfig, HelpSetup, PPOConfig, from_dict, to_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.formats import (
    HELP_SETUP_ADDED,
    RUN_ADDED,
    completed,
    missing_fields,
    older_parts,
    run_class,
    run_missing,
)
from ask4help.runs import AgentRun, HelpRun, run_to_dict

POLICY_KIND = "ask4help-policy"  # ask4help.help.train.POLICY_KIND (this module sits below help/)
WHAT = (
    "a .safetensors checkpoint, a run directory (config.json), a sweep's results.json (or its directory) "
    "or a .calibration.json"
)


@dataclass(frozen=True)
class Change:
    """One file's migration: what it lacked of the current format (empty: it is current) and its new content."""

    path: Path
    kind: str  # "checkpoint", "run config", "sweep results" or "calibration"
    older: tuple[str, ...] = ()
    data: bytes | None = None  # None: the file stays as it is

    @property
    def current(self) -> bool:
        return not self.older


# --------------------------------------------------------------------------- metadata and runs
def upgrade_run(run: Mapping, where: str, error: type[Exception] = Ask4HelpError, field: str = "run") -> dict:
    """A stored run dict with every absent field filled with its default, checked and written as
    :func:`ask4help.runs.run_to_dict` writes it."""
    from ask4help.validation import parse

    cls = run_class(run)
    raw = completed(cls, {k: v for k, v in run.items() if k != "kind"}, RUN_ADDED)
    return run_to_dict(parse(cls, raw, where, error, field))


def upgrade_meta(meta: Mapping, where: str, error: type[Exception] = CheckpointError) -> dict:
    """A checkpoint's (or run directory's) metadata in the current format: ``model_config.help_setup``
    completed (:data:`ask4help.formats.HELP_SETUP_ADDED`) and ``extra.run`` completed."""
    out = copy.deepcopy(dict(meta))
    mc = out.get("model_config")
    if out.get("kind") == POLICY_KIND and isinstance(mc, dict) and missing_fields(HelpSetup, mc.get("help_setup")):
        raw = completed(HelpSetup, mc["help_setup"], HELP_SETUP_ADDED)
        out["model_config"] = {
            **mc,
            "help_setup": to_dict(from_dict(HelpSetup, raw, where, error, "model_config.help_setup")),
        }
    extra = out.get("extra")
    if isinstance(extra, dict) and run_missing(extra.get("run")):
        extra["run"] = upgrade_run(extra["run"], where, error, "extra.run")
    return out


def rebuilt_run(ppo: Mapping, meta: Mapping, where: str) -> dict:
    """The run of a run directory written before runs were values, from its config.json's ``ppo``
    and (current) metadata: what ``--resume`` continued it as."""
    extra = meta.get("extra") or {}
    task = extra.get("task_ref") or meta["task"]
    ppo_cfg = from_dict(PPOConfig, ppo, where, Ask4HelpError, "ppo")
    if meta.get("kind") == POLICY_KIND:
        setup = from_dict(
            HelpSetup, meta["model_config"]["help_setup"], where, Ask4HelpError, "run.model_config.help_setup"
        )
        run = HelpRun(
            task=task,
            ppo=ppo_cfg,
            setup=setup,
            agent=str(extra.get("agent") or ""),
            agent_checksum=str(extra.get("agent_checksum") or ""),
            success_predictor=str(extra.get("success_predictor") or ""),
            success_predictor_checksum=extra.get("success_predictor_checksum"),
            init_from=str(extra.get("init_from") or ""),
        )
    else:
        run = AgentRun(
            task=task,
            ppo=ppo_cfg,
            agent=from_dict(AgentConfig, meta.get("model_config") or {}, where, Ask4HelpError, "run.model_config"),
        )
    return run_to_dict(run)


# --------------------------------------------------------------------------- files
def tensor_bytes(blob: bytes) -> dict[str, tuple[str, tuple[int, ...], bytes]]:
    """Each tensor of a safetensors file's bytes: ``name -> (dtype, shape, raw bytes)``."""
    (n,) = struct.unpack("<Q", blob[:8])
    header, base = json.loads(blob[8 : 8 + n]), 8 + n
    return {
        k: (v["dtype"], tuple(v["shape"]), blob[base + v["data_offsets"][0] : base + v["data_offsets"][1]])
        for k, v in header.items()
        if k != "__metadata__"
    }


def _checkpoint(path: Path) -> Change:
    from safetensors import safe_open
    from safetensors.torch import save

    meta = read_checkpoint_meta(path, allow_older=True)
    older = older_parts(meta)
    if not older:
        return Change(path, "checkpoint")
    new_meta = json.loads(json.dumps(upgrade_meta(meta, f"checkpoint {path}"), sort_keys=True))  # as save_checkpoint
    old = path.read_bytes()
    with safe_open(str(path), framework="pt") as f:
        metadata = {**(f.metadata() or {}), META_KEY: json.dumps(new_meta)}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    new = save(tensors, metadata=metadata)
    if tensor_bytes(new) != tensor_bytes(old):
        raise CheckpointError(f"checkpoint {path}: its tensors would change in the migration; left as it is")
    return Change(path, "checkpoint", tuple(older), new)


def _run_config(path: Path) -> Change:
    from ask4help.rl.run_dir import RunConfigFile
    from ask4help.validation import parse, read_json_file

    where = f"run config {path}"
    data = read_json_file(path, where)
    parse(RunConfigFile, data, where)
    meta = data["run"]
    no_run = (meta.get("extra") or {}).get("run") is None
    older = older_parts(meta) + ["run.extra.run"] * no_run
    if not older:
        return Change(path, "run config")
    new_meta = upgrade_meta(meta, where, Ask4HelpError)
    if no_run:
        new_meta["extra"] = {**(new_meta.get("extra") or {}), "run": rebuilt_run(data["ppo"], new_meta, where)}
    text = json.dumps({**data, "run": new_meta}, indent=2, sort_keys=True, default=str) + "\n"  # as write_config
    return Change(path, "run config", tuple(older), text.encode())


def _results(path: Path) -> Change:
    from ask4help.evaluation.report import TABLES, ResultsFile
    from ask4help.validation import parse, read_json_file

    where = f"{path} is not a sweep's results.json"
    data = read_json_file(path, str(path))
    parse(ResultsFile, data, where)
    older = ["plot_metrics"] * ("plot_metrics" not in data) + run_missing(data.get("run"))
    if not older:
        return Change(path, "sweep results")
    meta = {k: v for k, v in data.items() if k not in TABLES and k != "run"}
    meta.setdefault("plot_metrics", ["spl"])  # what the report plotted for results that named none
    if "run" in data:
        meta["run"] = upgrade_run(data["run"], str(path)) if run_missing(data["run"]) else data["run"]
    tables = {k: v for k, v in data.items() if k in TABLES}
    return Change(path, "sweep results", tuple(older), (json.dumps({**meta, **tables}, indent=1) + "\n").encode())


def _calibration(path: Path) -> Change:
    from ask4help.evaluation.calibration import CalibrationFile
    from ask4help.validation import parse, read_json_file

    where = f"calibration file {path}"
    parse(CalibrationFile, read_json_file(path, where), where)
    return Change(path, "calibration")


def plan(path: str | Path) -> list[Change]:
    """What migrating ``path`` changes, file by file (nothing is written); a one-line
    :class:`Ask4HelpError` for a path that is none of :data:`WHAT` or a file that does not read."""
    path = Path(path)
    if path.is_dir():
        if (path / "config.json").is_file():
            return [_run_config(path / "config.json")] + [
                _checkpoint(p) for p in sorted(path.rglob("*.safetensors")) if not p.name.startswith(".")
            ]
        if (path / "results.json").is_file():
            return [_results(path / "results.json")]
        raise Ask4HelpError(f"{path}: a directory without config.json or results.json; expected {WHAT}")
    if not path.exists():
        raise Ask4HelpError(f"{path}: no such file or directory; expected {WHAT}")
    name = path.name
    if name.endswith(".safetensors"):
        return [_checkpoint(path)]
    if name.endswith(".calibration.json"):
        return [_calibration(path)]
    if name == "results.json":
        return [_results(path)]
    if name == "config.json":
        return [_run_config(path)]
    raise Ask4HelpError(f"{path}: not a file ask4help migrates; expected {WHAT}")


def apply(changes: list[Change], backup: bool = False) -> None:
    """Write every changed file atomically (``FILE.bak`` first with ``backup``), then check that
    each now reads as current."""
    for c in changes:
        if c.data is None:
            continue
        if backup:
            atomic_write_bytes(c.path.with_name(c.path.name + ".bak"), c.path.read_bytes())
        atomic_write_bytes(c.path, c.data)
        again = plan(c.path)[0]
        if not again.current:  # pragma: no cover - a bug in this module, not in the file
            raise Ask4HelpError(f"{c.path}: still lacks {', '.join(again.older)} after the migration")


def describe(c: Change, check: bool) -> str:
    """The line ``ask4help migrate`` prints for one file."""
    if c.current:
        note = ": its rows are measurements, nothing to migrate" if c.kind == "calibration" else ""
        return f"{c.path}: up to date ({c.kind}{note})"
    lacked = ", ".join(c.older[:4]) + (f" and {len(c.older) - 4} more" if len(c.older) > 4 else "")
    same = "; tensors byte-identical" if c.kind == "checkpoint" else ""
    return f"{c.path}: {'would migrate' if check else 'migrated'} ({c.kind} lacking {lacked}){same}"


def as_changes(paths: list[Any]) -> list[Change]:
    """Every file's change for ``paths``, all worked out before any is written (one bad path: nothing changes)."""
    return [c for p in paths for c in plan(p)]


__all__ = [
    "Change",
    "apply",
    "as_changes",
    "describe",
    "plan",
    "rebuilt_run",
    "tensor_bytes",
    "upgrade_meta",
    "upgrade_run",
]
