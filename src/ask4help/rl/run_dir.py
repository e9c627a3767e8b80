"""A run directory's files: their names, its ``config.json`` and its checkpoint directories.

A run directory (written by :class:`~ask4help.rl.ppo.PPOTrainer` and its callbacks; what a
checkpoint directory holds is :mod:`ask4help.rl.trainer_state`'s)::

    out_dir/config.json                    the run (PPO config, run metadata, autoreset mode, world size)
    out_dir/model.safetensors              the final policy
    out_dir/tb/                            TensorBoard scalars
    out_dir/checkpoints/step_<N>/          one resumable checkpoint per ``checkpoint_every`` frames
    out_dir/evaluations.json, best.*       ``train --eval-every`` (:mod:`ask4help.evaluation.eval_callback`)

This module only finds and reads them: the newest complete checkpoint (a directory half written
by a killed process is never one), the newest one that reads back, the checked ``config.json``
and the run it records.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field
from typing_extensions import TypedDict

from ask4help.checkpoint import read_checkpoint_meta
from ask4help.config import PPOConfig, from_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.rl.state import ResumeWarning
from ask4help.runs import AgentRun, HelpRun, SweepRun

MODEL_FILE = "model.safetensors"
TRAINER_STATE_FILE = "trainer_state.safetensors"
CONFIG_FILE = "config.json"


def rank_state_file(rank: int) -> str:
    """The trainer-state file of ``rank`` inside a checkpoint directory (rank 0: the usual one)."""
    return TRAINER_STATE_FILE if rank == 0 else f"trainer_state_rank{rank}.safetensors"


def checkpoint_dirs(
    out_dir: str | os.PathLike, required: Iterable[str] = (MODEL_FILE, TRAINER_STATE_FILE)
) -> list[Path]:
    """The ``checkpoints/step_*`` directories under ``out_dir`` holding every ``required`` file,
    newest first (a directory half written by a killed process is never among them)."""
    root = Path(out_dir) / "checkpoints"
    if not root.is_dir():
        return []
    found = []
    for d in root.iterdir():
        name = d.name
        if name.startswith("step_") and name[5:].isdigit() and d.is_dir():
            if all((d / f).is_file() for f in required):
                found.append((int(name[5:]), d))
    return [d for _, d in sorted(found, reverse=True)]


def latest_checkpoint(out_dir: str | os.PathLike) -> Path | None:
    """The newest complete ``checkpoints/step_*`` directory under ``out_dir`` (or None)."""
    dirs = checkpoint_dirs(out_dir)
    return dirs[0] if dirs else None


def first_readable(candidates: list[Path], read: Callable[[Path], Any], where: Path) -> tuple[Path, Any]:
    """``(directory, read(directory))`` for the newest candidate that reads without a
    :class:`CheckpointError`; a :class:`ResumeWarning` names the ones skipped."""
    if not candidates:
        raise CheckpointError(f"no checkpoint to resume from in {where}")
    skipped = []
    for d in candidates:
        try:
            got = read(d)
        except CheckpointError as e:
            skipped.append((d, e))
            continue
        if skipped:
            names = ", ".join(x.name for x, _ in skipped)
            warnings.warn(
                f"resume: skipped the newer checkpoint(s) {names}, unreadable ({skipped[0][1]}); "
                f"resuming from {d.name}",
                ResumeWarning,
                stacklevel=3,
            )
        return d, got
    if len(skipped) == 1:
        raise skipped[0][1]
    raise CheckpointError(f"no readable checkpoint in {where} ({len(skipped)} tried); the newest: {skipped[0][1]}")


class RunConfigFile(TypedDict):
    """The schema of a run directory's ``config.json`` (written by :meth:`PPOTrainer.write_config`)."""

    ppo: dict[str, Any]
    run: dict[str, Any]
    autoreset_mode: Literal["NextStep", "SameStep"]
    world_size: Annotated[int, Field(ge=1)]


def read_run_config(run_dir: str | os.PathLike, flag: str = "--resume") -> tuple[PPOConfig, dict]:
    """``(PPO config, run metadata)`` of a run directory's config.json, every field checked; a
    one-line :class:`Ask4HelpError` when the directory is not a run or its config is damaged."""
    from ask4help.validation import parse, read_json_file

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise Ask4HelpError(f"{flag} {run_dir}: no such run directory")
    path = run_dir / CONFIG_FILE
    if not path.exists():
        raise Ask4HelpError(f"{flag} {run_dir}: not a run directory (no {CONFIG_FILE})")
    data = parse(RunConfigFile, read_json_file(path, f"{flag} {path}"), f"{flag} {path}")
    ppo = from_dict(PPOConfig, data["ppo"], f"{flag} {path}", field="ppo")
    run = data["run"]
    if not isinstance(run.get("task"), str) or not isinstance(run.get("kind"), str):
        raise Ask4HelpError(f"{flag} {path}: run.task and run.kind must be strings")
    return ppo, run


def is_complete_checkpoint(path: str | os.PathLike, world_size: int) -> bool:
    """True when ``path`` holds the model and the state file of each of ``world_size`` ranks."""
    path = Path(path)
    return (path / MODEL_FILE).is_file() and all((path / rank_state_file(r)).is_file() for r in range(world_size))


def latest_complete_checkpoint(out_dir: str | os.PathLike, world_size: int) -> Path | None:
    """The newest ``checkpoints/step_*`` under ``out_dir`` with every rank's state (or None)."""
    dirs = checkpoint_dirs(out_dir, [MODEL_FILE, *(rank_state_file(r) for r in range(world_size))])
    return dirs[0] if dirs else None


def model_is_current(path: Path, step: int) -> bool:
    """Whether the model checkpoint ``path`` holds step ``step``."""
    try:
        return read_checkpoint_meta(path).get("steps") == step
    except CheckpointError:
        return False


def read_run(run_dir: Path | str) -> tuple[AgentRun | HelpRun | SweepRun, dict]:
    """``(run, checkpoint metadata)`` of a run directory (its config.json's ``run.extra.run``)."""
    from ask4help.formats import older_message, older_parts, run_from_dict

    _, meta = read_run_config(run_dir)
    where = f"--resume {run_dir}: config.json"
    run = (meta.get("extra") or {}).get("run")
    parts = older_parts(meta) if run is not None else ["run.extra.run"]  # none: written before runs were values
    if parts:
        raise Ask4HelpError(older_message(where, parts, run_dir))
    return run_from_dict(run, where, run_dir), meta


__all__ = [
    "CONFIG_FILE",
    "MODEL_FILE",
    "TRAINER_STATE_FILE",
    "RunConfigFile",
    "checkpoint_dirs",
    "first_readable",
    "is_complete_checkpoint",
    "latest_checkpoint",
    "latest_complete_checkpoint",
    "model_is_current",
    "rank_state_file",
    "read_run",
    "read_run_config",
]
