"""Trainer state on disk: the run directory's layout, the schemas of what a checkpoint and a run's
``config.json`` hold, finding the checkpoint to resume from, and the JSON forms of RNG states.

Everything here is about files; :class:`ask4help.rl.ppo.PPOTrainer` decides when to write them
and how a resumed trainer continues (its ``_trainer_state`` / ``_apply_resume_point``).
"""

from __future__ import annotations

import os
import random
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field
from typing_extensions import Annotated, NotRequired, TypedDict

from ask4help.config import PPOConfig, from_dict
from ask4help.errors import Ask4HelpError, CheckpointError

MODEL_FILE = "model.safetensors"
TRAINER_STATE_FILE = "trainer_state.safetensors"
CONFIG_FILE = "config.json"
TRAINER_STATE_KIND = "trainer-state"


class ResumeWarning(UserWarning):
    """A resume that works but is not what the user may assume (a skipped checkpoint, a
    continuation that is not exact). The CLI prints it as one ``warning:`` line."""


class TrainerStateExtra(TypedDict):
    """The schema of ``trainer_state.safetensors``'s ``extra`` metadata (checked before resuming)."""

    update: Annotated[int, Field(ge=0)]
    ppo_config: dict[str, Any]
    autoreset_mode: Literal["NextStep", "SameStep"]
    optim_param_groups: list[dict[str, Any]]
    rng_numpy: dict[str, Any]
    rng_python: list[Any]
    obs_is_dict: bool
    text_obs: NotRequired[dict[str, Any]]  # non-numeric observation keys (a text mission), as lists
    env_states: list[Any] | None
    episode_window: Any
    last_stats: dict[str, float | int | None]
    rank: Annotated[int, Field(ge=0)]
    world_size: Annotated[int, Field(ge=1)]


def _obs_items(obs: Any) -> tuple[bool, dict[str, np.ndarray]]:
    if isinstance(obs, Mapping):
        return True, {k: np.asarray(v) for k, v in obs.items()}
    return False, {"obs": np.asarray(obs)}


def _json_rng_numpy() -> dict:
    s = np.random.get_state(legacy=False)
    return {"bit_generator": s["bit_generator"],
            "state": {"key": [int(x) for x in s["state"]["key"]], "pos": int(s["state"]["pos"])},
            "has_gauss": int(s["has_gauss"]), "gauss": float(s["gauss"])}


def _set_rng_numpy(s: Mapping) -> None:
    np.random.set_state({"bit_generator": s["bit_generator"],
                         "state": {"key": np.asarray(s["state"]["key"], dtype=np.uint32),
                                   "pos": int(s["state"]["pos"])},
                         "has_gauss": int(s["has_gauss"]), "gauss": float(s["gauss"])})


def _json_rng_python() -> list:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_rng_python(s: list) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))


def checkpoint_dirs(out_dir: str | os.PathLike, required: Iterable[str] = (MODEL_FILE, TRAINER_STATE_FILE)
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
            warnings.warn(f"resume: skipped the newer checkpoint(s) {names}, unreadable ({skipped[0][1]}); "
                          f"resuming from {d.name}", ResumeWarning, stacklevel=3)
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


__all__ = ["CONFIG_FILE", "MODEL_FILE", "TRAINER_STATE_FILE", "TRAINER_STATE_KIND", "ResumeWarning",
           "RunConfigFile", "TrainerStateExtra", "checkpoint_dirs", "first_readable", "latest_checkpoint",
           "read_run_config"]
