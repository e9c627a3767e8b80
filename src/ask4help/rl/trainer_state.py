"""Checkpoints and exact resume of a :class:`~ask4help.rl.ppo.PPOTrainer` (single process or DD-PPO).

A checkpoint directory, ``out_dir/checkpoints/step_<N>/`` of a run directory
(:mod:`ask4help.rl.run_dir` names its files and finds the checkpoints)::

    model.safetensors                  the policy + run metadata (loadable on its own)
    trainer_state.safetensors          optimizer tensors, torch RNGs, the current observation batch,
                                       recurrent state, episode-start / pending-autoreset flags,
                                       running episode counters; its JSON metadata holds counters,
                                       Adam's param groups, numpy / python RNG states, the episode
                                       window, the envs' states, why the run stopped early and the
                                       callbacks' own state
    trainer_state_rank<r>.safetensors  (DD-PPO, r > 0) rank r's own rollout, env and RNG state

Checkpoints are taken at rollout boundaries. Rank 0 writes the directory (to a temporary name,
then renamed), then every other rank adds its state file; the collective makes a failure on any
rank an error on all. Env internals come from the envs' optional ``get_state()`` /
``set_state(state)`` (:class:`~ask4help.rl.autoreset.AutoresetAdapter`); without them resume
still works but starts fresh episodes, with a :class:`ResumeWarning` saying it is not exact.

Resume: rank 0 picks the newest checkpoint with every rank's file that reads back (a newer,
unreadable one is skipped with a :class:`ResumeWarning`) and tells the others; every rank loads
the model and optimizer from it and its own state. The world size must be the one that wrote it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, NotRequired, Protocol

import numpy as np
import torch
from pydantic import Field
from typing_extensions import TypedDict

from ask4help.checkpoint import load_checkpoint, save_checkpoint
from ask4help.config import PPOConfig, from_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.rl.run_dir import MODEL_FILE, TRAINER_STATE_FILE, checkpoint_dirs, first_readable, rank_state_file
from ask4help.rl.state import ResumeWarning, TrainerState

TRAINER_STATE_KIND = "trainer-state"


class Checkpointable(Protocol):
    """What this module reads of a trainer (:class:`~ask4help.rl.ppo.PPOTrainer`): its one
    :class:`~ask4help.rl.state.TrainerState` (the only thing a resume writes, besides the weights
    and the optimizer), and what a checkpoint holds or checks besides it."""

    state: TrainerState
    cfg: PPOConfig
    collective: Any  # ask4help.rl.collective.Local or TorchDistributed
    run_metadata: dict
    policy: torch.nn.Module
    optimizer: torch.optim.Optimizer
    device: torch.device
    env_seed: int

    def save_model(self, path: str | os.PathLike) -> None: ...

    def reset_envs(self, seed: int | None) -> None: ...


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
    stop_reason: NotRequired[str | None]  # why a callback ended the run early (None: it did not)
    callbacks: NotRequired[dict[str, Any]]  # the callbacks' own state (TrainerState.callbacks)
    rank: Annotated[int, Field(ge=0)]
    world_size: Annotated[int, Field(ge=1)]


def _obs_items(obs: Any) -> tuple[bool, dict[str, np.ndarray]]:
    if isinstance(obs, Mapping):
        return True, {k: np.asarray(v) for k, v in obs.items()}
    return False, {"obs": np.asarray(obs)}


def _json_rng_numpy() -> dict:
    s = np.random.get_state(legacy=False)
    return {
        "bit_generator": s["bit_generator"],
        "state": {"key": [int(x) for x in s["state"]["key"]], "pos": int(s["state"]["pos"])},
        "has_gauss": int(s["has_gauss"]),
        "gauss": float(s["gauss"]),
    }


def _set_rng_numpy(s: Mapping) -> None:
    np.random.set_state(
        {
            "bit_generator": s["bit_generator"],
            "state": {"key": np.asarray(s["state"]["key"], dtype=np.uint32), "pos": int(s["state"]["pos"])},
            "has_gauss": int(s["has_gauss"]),
            "gauss": float(s["gauss"]),
        }
    )


def _json_rng_python() -> list:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_rng_python(s: list) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))


# --------------------------------------------------------------------------- saving
def _agree(collective, error: BaseException | None, what: str) -> None:
    """Raise on every rank when some rank failed (its own error where it has one)."""
    if not collective.all_true(error is None):
        if error is not None:
            raise error
        raise CheckpointError(what)


def state_of(tr: Checkpointable) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of this process's ``trainer_state`` file: optimizer, RNGs, rollout, envs."""
    ts, ro = tr.state, tr.state.rollout
    is_dict, obs_items = _obs_items(ro.next_obs)
    tensors: dict[str, torch.Tensor] = {
        "rng/torch": torch.get_rng_state(),
        "rng/trainer": ro.generator.get_state(),
        **({"rng/update": ts.update_generator.get_state()} if ts.own_update_generator else {}),
        "rollout/rnn_state": ro.rnn,
        "rollout/episode_start": torch.from_numpy(ro.adapter.episode_start.copy()),
        "rollout/autoreset": torch.from_numpy(ro.adapter.pending.copy()),
        "rollout/ep_return": torch.from_numpy(ro.ep_return.copy()),
        "rollout/ep_length": torch.from_numpy(ro.ep_length.copy()),
    }
    text_obs = {}
    for k, v in obs_items.items():
        if v.dtype.kind in "USO":  # text (a mission): kept in the JSON metadata, not as a tensor
            text_obs[k] = v.tolist()
        else:
            tensors[f"rollout/obs/{k}"] = torch.from_numpy(np.ascontiguousarray(v).copy())
    opt = tr.optimizer.state_dict()
    for pid, st in opt["state"].items():
        for k, v in st.items():
            tensors[f"optim/state/{pid}/{k}"] = v if isinstance(v, torch.Tensor) else torch.tensor(v)
    meta = {
        "kind": TRAINER_STATE_KIND,
        "task": tr.run_metadata.get("task"),
        "observation_spec": tr.run_metadata.get("observation_spec"),
        "steps": ro.global_step,
        "extra": {
            "update": ts.update,
            "ppo_config": dataclasses.asdict(tr.cfg),
            "autoreset_mode": ro.adapter.mode,
            "optim_param_groups": opt["param_groups"],
            "rng_numpy": _json_rng_numpy(),
            "rng_python": _json_rng_python(),
            "obs_is_dict": is_dict,
            "text_obs": text_obs,
            "env_states": ro.adapter.get_state(),
            "episode_window": ts.window.state(),
            "last_stats": ts.last_stats,
            "stop_reason": ts.stop_reason,
            "callbacks": ts.callbacks,
            "rank": tr.collective.rank,
            "world_size": tr.collective.world_size,
        },
    }
    try:
        json.dumps(meta)
    except TypeError as e:
        where = "a callback's state" if _json_fails(ts.callbacks) else "env get_state()"
        raise Ask4HelpError(f"{where} must return JSON-able data: {e}") from None
    return tensors, meta


def _json_fails(value: Any) -> bool:
    try:
        json.dumps(value)
    except TypeError:
        return True
    return False


def _write_directory(tr: Checkpointable, path: Path) -> None:
    """Rank 0: model + trainer state into ``path``, written under a temporary name and renamed."""
    tensors, meta = state_of(tr)
    tmp = path.parent / f".tmp-{path.name}"
    if tmp.exists():
        shutil.rmtree(tmp)
    save_checkpoint(tmp / TRAINER_STATE_FILE, tensors, meta)
    tr.save_model(tmp / MODEL_FILE)
    if path.exists():  # re-saving the same step: swap the old directory out
        old = path.parent / f".old-{path.name}"
        if old.exists():
            shutil.rmtree(old)
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old)
    else:
        os.replace(tmp, path)


def save(tr: Checkpointable, path: Path) -> Path:
    """Write checkpoint directory ``path`` (a collective: every rank calls it)."""
    coll, error = tr.collective, None
    if coll.is_main:
        try:
            _write_directory(tr, path)
        except BaseException as e:  # noqa: BLE001 - re-raised by _agree, after telling the others
            error = e
    _agree(coll, error, f"rank 0 failed to write checkpoint {path}")
    if not coll.is_main:
        try:
            tensors, meta = state_of(tr)
            tensors = {k: v for k, v in tensors.items() if not k.startswith("optim/")}  # identical on all ranks
            meta["extra"].pop("optim_param_groups", None)
            save_checkpoint(path / rank_state_file(coll.rank), tensors, meta)
        except BaseException as e:  # noqa: BLE001
            error = e
    _agree(coll, error, f"another rank failed to write its state into {path}")
    return path


# --------------------------------------------------------------------------- resuming
def _read_point(tr: Checkpointable, path: Path) -> tuple[dict, dict, dict]:
    """``(trainer tensors, trainer meta, model weights)`` of rank 0's files in ``path``, every file
    and field checked; nothing of the trainer is changed."""
    from ask4help.validation import parse

    tensors, meta = load_checkpoint(path / TRAINER_STATE_FILE, expect_kind=TRAINER_STATE_KIND)
    weights, model_meta = load_checkpoint(
        path / MODEL_FILE,
        expect_kind=tr.run_metadata["kind"],
        expect_observation_spec=tr.run_metadata.get("observation_spec"),
    )
    where = f"checkpoint {path / TRAINER_STATE_FILE}"
    if not isinstance(meta.get("steps"), int):
        raise CheckpointError(f"{where}: steps: missing")
    parse(TrainerStateExtra, meta.get("extra"), where, CheckpointError, "extra")
    from_dict(PPOConfig, meta["extra"]["ppo_config"], where, CheckpointError, "extra.ppo_config")
    if model_meta.get("steps") != meta.get("steps"):
        raise CheckpointError(
            f"checkpoint {path}: model and trainer state are from different "
            f"steps ({model_meta.get('steps')} vs {meta.get('steps')})"
        )
    needed = [
        "rng/torch",
        "rng/trainer",
        "rollout/rnn_state",
        "rollout/episode_start",
        "rollout/autoreset",
        "rollout/ep_return",
        "rollout/ep_length",
    ]
    missing = [k for k in needed if k not in tensors]
    if missing:
        raise CheckpointError(f"{where}: tensor {missing[0]!r} is missing")
    return tensors, meta, weights


def _pick(tr: Checkpointable, where: Path | None) -> tuple[Path, tuple[dict, dict, dict]]:
    """Rank 0: the checkpoint to resume from (a directory, or the newest readable under a run) and
    its rank-0 files."""
    world = tr.collective.world_size
    if where is None:
        raise CheckpointError("resume() needs a path when the trainer has no out_dir")

    def read_all(d: Path):
        point = _read_point(tr, d)
        for r in range(1, world):
            load_checkpoint(d / rank_state_file(r), expect_kind=TRAINER_STATE_KIND)
        return point

    if (where / TRAINER_STATE_FILE).exists():
        ckpt, point = where, read_all(where)
    else:
        dirs = checkpoint_dirs(where, [MODEL_FILE, *(rank_state_file(r) for r in range(world))])
        if not dirs and world > 1:
            raise CheckpointError(f"no complete {world}-rank checkpoint to resume from in {where}")
        ckpt, point = first_readable(dirs, read_all, where)
    saved = point[1]["extra"]["world_size"]
    if saved != world:
        raise CheckpointError(
            f"checkpoint {ckpt} was written by {saved} rank(s), this run has {world}: resume with the same world size"
        )
    return ckpt, point


def resume(tr: Checkpointable, path: Path | None) -> Path:
    """Load checkpoint directory ``path``, or the newest readable one under run directory ``path``,
    into ``tr`` (a collective) and return its directory."""
    coll = tr.collective
    picked, point, error = None, None, None
    if coll.is_main:
        try:
            ckpt, point = _pick(tr, path)
            picked = str(ckpt)
        except Ask4HelpError as e:
            error = str(e)
    picked, error = coll.broadcast_object((picked, error))
    if error is not None:
        raise CheckpointError(error)
    ckpt, failure = Path(picked), None
    try:
        _load(tr, ckpt, point if point is not None else _read_point(tr, ckpt))
    except BaseException as e:  # noqa: BLE001
        failure = e
    _agree(coll, failure, f"another rank failed to resume from {ckpt}")
    return ckpt


def _load(tr: Checkpointable, path: Path, point: tuple[dict, dict, dict]) -> None:
    tensors, meta, weights = point
    extra, mode, rank = meta["extra"], tr.state.rollout.adapter.mode, tr.collective.rank
    _check_config(tr.cfg, extra["ppo_config"], path)
    if extra["autoreset_mode"] != mode:
        raise CheckpointError(
            f"checkpoint {path} was made with autoreset mode {extra['autoreset_mode']}, the envs use {mode}"
        )
    try:
        tr.policy.load_state_dict({k: v.to(tr.device) for k, v in weights.items()})
    except RuntimeError as e:
        why = " ".join(str(e).split())[:300]
        raise CheckpointError(f"checkpoint {path} does not fit this policy: {why}") from None
    opt_state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("optim/state/"):
            try:
                pid, name = k[len("optim/state/") :].split("/", 1)
                opt_state.setdefault(int(pid), {})[name] = v.to(tr.device) if name != "step" else v
            except ValueError:
                raise CheckpointError(f"checkpoint {path}: bad optimizer tensor name {k!r}") from None
    try:
        tr.optimizer.load_state_dict({"state": opt_state, "param_groups": extra["optim_param_groups"]})
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path}: optimizer state does not fit: {e}") from None
    if rank > 0:  # this rank's own rollout, env and RNG state
        own_path = path / rank_state_file(rank)
        tensors, own = load_checkpoint(own_path, expect_kind=TRAINER_STATE_KIND)
        if own.get("steps") != meta.get("steps") or own.get("extra", {}).get("rank") != rank:
            raise CheckpointError(f"{own_path} does not belong to rank {rank} at step {meta.get('steps')}")
        meta = own
    try:
        _load_rollout(tr, tensors, meta)
    except (KeyError, TypeError, ValueError, IndexError, RuntimeError) as e:
        raise CheckpointError(
            f"checkpoint {path}: trainer state does not fit this run "
            f"({type(e).__name__}: {' '.join(str(e).split())[:200]})"
        ) from None


def _load_rollout(tr: Checkpointable, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Counters, episode window, rollout and env state, RNGs (not the model or optimizer)."""
    extra, st, ro = meta["extra"], tr.state, tr.state.rollout
    ro.global_step, st.update = int(meta["steps"]), int(extra["update"])
    st.window.load_state(extra["episode_window"])
    st.last_stats = dict(extra.get("last_stats") or {})
    st.stop_reason = extra.get("stop_reason")
    st.callbacks = dict(extra.get("callbacks") or {})
    if extra["env_states"] is not None and ro.adapter.can_save_state:
        if extra["obs_is_dict"]:
            ro.next_obs = {
                k[len("rollout/obs/") :]: v.numpy() for k, v in tensors.items() if k.startswith("rollout/obs/")
            }
            ro.next_obs.update({k: np.array(v) for k, v in (extra.get("text_obs") or {}).items()})
        else:
            ro.next_obs = tensors["rollout/obs/obs"].numpy()
        ro.rnn = tensors["rollout/rnn_state"].to(tr.device)
        ro.ep_return = tensors["rollout/ep_return"].numpy().copy()
        ro.ep_length = tensors["rollout/ep_length"].numpy().copy()
        if not ro.adapter.set_state(
            extra["env_states"], tensors["rollout/episode_start"].numpy(), tensors["rollout/autoreset"].numpy()
        ):
            warnings.warn(
                "resume: cannot restore the vector env's pending autoresets; the continuation is not exact",
                ResumeWarning,
                stacklevel=2,
            )
    else:
        warnings.warn(
            "resume: the envs have no get_state()/set_state(); continuing with fresh episodes "
            "(not an exact continuation)",
            ResumeWarning,
            stacklevel=2,
        )
        tr.reset_envs(seed=tr.env_seed + st.update)
    torch.set_rng_state(tensors["rng/torch"])
    ro.generator.set_state(tensors["rng/trainer"])
    if st.own_update_generator:  # overlap: the update's own minibatch orders
        if "rng/update" not in tensors:
            warnings.warn(
                "resume: the checkpoint has no update generator (it was made without overlap); the "
                "continuation is not identical to an uninterrupted run",
                ResumeWarning,
                stacklevel=2,
            )
        else:
            st.update_generator.set_state(tensors["rng/update"])
    _set_rng_numpy(extra["rng_numpy"])
    _set_rng_python(extra["rng_python"])


def _check_config(cfg: PPOConfig, saved: Mapping[str, Any], path: Path) -> None:
    now = dataclasses.asdict(cfg)
    must = ("num_envs", "num_steps", "seed")
    bad = [f"{k}: checkpoint {saved.get(k)!r}, now {now[k]!r}" for k in must if saved.get(k) != now[k]]
    if bad:
        raise CheckpointError(f"checkpoint {path} does not fit this PPO config ({'; '.join(bad)})")
    soft = [
        k
        for k in now
        if k not in must
        and k in saved
        and saved[k] != now[k]
        and k not in ("checkpoint_every", "log_every", "torch_threads")
    ]
    if soft:
        warnings.warn(
            f"resume: PPO config differs from the checkpoint in {', '.join(soft)}; the continuation "
            "is not identical to an uninterrupted run",
            ResumeWarning,
            stacklevel=3,
        )


__all__ = [
    "TRAINER_STATE_KIND",
    "Checkpointable",
    "ResumeWarning",
    "TrainerStateExtra",
    "resume",
    "save",
    "state_of",
]
