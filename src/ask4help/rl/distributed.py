"""DD-PPO: synchronous data-parallel PPO over processes and machines (``torch.distributed``).

Every rank (one process, usually one GPU) runs its own :class:`~ask4help.rl.ppo.PPOTrainer` loop
over its own ``cfg.num_envs`` envs; the ranks only meet in the collectives below, so a run with
``W`` ranks is PPO with ``W * num_envs`` envs (``cfg.total_steps`` counts the frames of all ranks).

- Construction broadcasts rank 0's parameters and buffers, so every rank starts identical.
- Every gradient step all-reduces the gradients of ``trainer.params`` as one flat buffer per dtype
  (in practice one buffer) and divides by ``W`` (a parameter whose grad is None on a rank counts
  as zeros there; one that is None on every rank stays None, as in a single process). Clipping
  and the Adam step then run on identical gradients, so the weights stay bit-identical.
- Seeding: rank ``r`` seeds torch/numpy/random and its sampling generator with ``cfg.seed + r``
  and resets its envs with ``cfg.seed + r * num_envs`` (gymnasium gives sub-env ``i`` the seed
  ``+ i``), so no two envs of the run share a seed.
- ``target_kl`` early stopping uses the KL averaged over ranks: all ranks stop at the same epoch.
- Logged stats (rank 0 only writes TensorBoard / progress): ``episode/<name>`` is the mean over
  the union of all ranks' episode windows (sums and counts gathered, i.e. weighted by episodes);
  ``episode/count`` is the sum over ranks; ``train/*`` losses are the mean over ranks
  (``grad_norm`` and ``lr`` are identical everywhere); ``perf/fps`` counts every rank's frames
  (``global_step`` already advances by ``num_envs * W`` per env step).

Checkpoints and resume
----------------------
Rank 0 writes the usual checkpoint directory ``checkpoints/step_N/`` (``model.safetensors`` +
``trainer_state.safetensors`` with the optimizer and rank 0's own rollout/env/RNG state), then
(after a barrier) every rank ``r > 0`` adds ``trainer_state_rank{r}.safetensors`` with ITS
rollout, env, episode-window and RNG state (no optimizer: it is identical on all ranks), and a
second barrier ends the save. Only rank 0 writes ``config.json``, ``tb/`` and ``model.safetensors``.
``out_dir`` is rank 0's (broadcast at construction), so it must be a filesystem all ranks see
(shared storage for multi-node runs).

``trainer.resume()`` on every rank: rank 0 picks the newest COMPLETE checkpoint (every rank's file
present: a save cut short by a crash is skipped) and broadcasts it; all ranks load the model and
optimizer from it, rank ``r`` its own state file. Resume is exact (bit-identical to an
uninterrupted run, when the envs offer ``get_state``/``set_state``) and needs the same world size;
a different one is refused (:class:`~ask4help.errors.CheckpointError`).

Not implemented: DD-PPO's straggler preemption (cutting the slow ranks' rollouts short once a
fixed fraction of the ranks has finished, habitat-lab's ``sync_frac``). Every rank always
collects ``num_steps`` steps, so the slowest rank sets the pace.

Launching
---------
Single node, 2 processes (one per GPU; on CPU-only machines gloo is used)::

    torchrun --nproc-per-node 2 -m ask4help train --task objectnav --agent PATH --out DIR

Multi-node, 2 machines x 8 GPUs (run on each node with its ``--node-rank``; HOST is node 0)::

    torchrun --nnodes 2 --node-rank 0 --nproc-per-node 8 \\
        --rdzv-backend c10d --rdzv-endpoint HOST:29500 -m ask4help train ... --out SHARED_DIR

In code (what ``ask4help train`` does)::

    ctx = init_distributed()              # reads RANK / WORLD_SIZE / LOCAL_RANK / MASTER_*
    try:
        trainer = make_trainer(ctx, policy, make_envs, cfg, out_dir=out, run_metadata=meta)
        trainer.train(progress=ctx.is_main)
    finally:
        cleanup()

``make_trainer`` returns a plain :class:`PPOTrainer` for a single process.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from ask4help.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.rl.ppo import (MODEL_FILE, TRAINER_STATE_FILE, TRAINER_STATE_KIND, PPOConfig, checkpoint_dirs,
                             first_readable,
                             PPOTrainer)


def rank_state_file(rank: int) -> str:
    """The trainer-state file of ``rank`` inside a checkpoint directory (rank 0: the usual one)."""
    return TRAINER_STATE_FILE if rank == 0 else f"trainer_state_rank{rank}.safetensors"


# --------------------------------------------------------------------------- process group
@dataclass(frozen=True)
class DistContext:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: str | None  # None: single process, no process group
    is_distributed: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value in (None, ""):
        return default
    try:
        return int(value)
    except ValueError:
        raise Ask4HelpError(f"environment variable {name}={value!r} is not an integer") from None


def init_distributed(backend: str | None = None, device: str | torch.device | None = None,
                     timeout: datetime.timedelta | None = None) -> DistContext:
    """Join the process group torchrun describes (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
    ``MASTER_ADDR``, ``MASTER_PORT``) or, without ``WORLD_SIZE > 1``, return a single-process
    context (no process group).

    Backend: ``nccl`` with device ``cuda:LOCAL_RANK`` when CUDA is available, else ``gloo`` on
    the CPU; ``backend`` / ``device`` override the choice (e.g. gloo + cpu for tests).
    """
    world_size = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", 0)
    cuda = torch.cuda.is_available()
    if device is None:
        device = f"cuda:{local_rank}" if cuda and (backend in (None, "nccl")) else "cpu"
    device = torch.device(device)
    if world_size <= 1:
        return DistContext(0, 1, 0, device, None, False)
    if not 0 <= rank < world_size:
        raise Ask4HelpError(f"RANK={rank} is outside WORLD_SIZE={world_size}")
    backend = backend or ("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)  # collectives on objects and barriers use it
    if dist.is_initialized():
        if dist.get_world_size() != world_size or dist.get_rank() != rank:
            raise Ask4HelpError("a process group is already initialised with another rank/size")
        return DistContext(rank, world_size, local_rank, device, dist.get_backend(), True)
    missing = [k for k in ("MASTER_ADDR", "MASTER_PORT") if not os.environ.get(k)]
    if missing:
        raise Ask4HelpError(f"WORLD_SIZE={world_size} but {', '.join(missing)} not set: launch "
                            "with torchrun (see ask4help.rl.distributed)")
    kwargs: dict[str, Any] = {}
    if timeout is not None:
        kwargs["timeout"] = timeout
    if backend == "nccl":
        kwargs["device_id"] = device
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world_size,
                            **kwargs)
    return DistContext(rank, world_size, local_rank, device, backend, True)


def cleanup() -> None:
    """Destroy the process group (if any)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


# --------------------------------------------------------------------------- flat collectives
def _groups(tensors: Iterable[torch.Tensor]) -> list[list[torch.Tensor]]:
    """Tensors grouped by (device, dtype), order kept: one flat buffer per group."""
    out: dict[tuple, list[torch.Tensor]] = {}
    for t in tensors:
        out.setdefault((t.device, t.dtype), []).append(t)
    return list(out.values())


@torch.no_grad()
def broadcast_tensors(tensors: Iterable[torch.Tensor], src: int = 0) -> None:
    """Overwrite ``tensors`` in place with ``src``'s values (one flat broadcast per dtype)."""
    for group in _groups(tensors):
        flat = torch.cat([t.reshape(-1) for t in group])
        dist.broadcast(flat, src=src)
        offset = 0
        for t in group:
            t.copy_(flat[offset:offset + t.numel()].view_as(t))
            offset += t.numel()


@torch.no_grad()
def all_reduce_gradients(params: list[nn.Parameter], world_size: int) -> None:
    """``p.grad <- mean over ranks`` (None counts as zeros) with one flat all-reduce per dtype.

    Each buffer carries one extra entry per parameter: how many ranks had a gradient, so a
    parameter without a gradient on every rank keeps ``grad = None``."""
    for group in _groups(params):
        parts = []
        for p in group:
            if p.grad is None:
                parts.append(torch.zeros(p.numel(), dtype=p.dtype, device=p.device))
            elif p.grad.is_sparse:
                raise Ask4HelpError("DD-PPO does not support sparse gradients")
            else:
                parts.append(p.grad.reshape(-1))
        flags = torch.tensor([p.grad is not None for p in group], dtype=group[0].dtype,
                             device=group[0].device)
        flat = torch.cat(parts + [flags])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        n = flat.numel() - len(group)
        grads = flat[:n].div_(world_size)
        offset = 0
        for p, had in zip(group, (flat[n:] > 0).tolist()):
            g = grads[offset:offset + p.numel()].view_as(p)
            offset += p.numel()
            if not had:
                continue
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)


# --------------------------------------------------------------------------- checkpoints
def is_complete_checkpoint(path: str | os.PathLike, world_size: int) -> bool:
    """True when ``path`` holds the model and the state file of each of ``world_size`` ranks."""
    path = Path(path)
    return (path / MODEL_FILE).is_file() and all((path / rank_state_file(r)).is_file()
                                                 for r in range(world_size))


def latest_complete_checkpoint(out_dir: str | os.PathLike, world_size: int) -> Path | None:
    """The newest ``checkpoints/step_*`` under ``out_dir`` with every rank's state (or None)."""
    dirs = checkpoint_dirs(out_dir, [MODEL_FILE, *(rank_state_file(r) for r in range(world_size))])
    return dirs[0] if dirs else None


def _read_all_ranks(ckpt: Path, world_size: int) -> None:
    """Every rank's file of ``ckpt`` loads (one-line CheckpointError otherwise)."""
    load_checkpoint(ckpt / MODEL_FILE)
    for r in range(world_size):
        load_checkpoint(ckpt / rank_state_file(r), expect_kind=TRAINER_STATE_KIND)


# --------------------------------------------------------------------------- trainer
class DistributedPPOTrainer(PPOTrainer):
    """:class:`PPOTrainer` for one rank of a DD-PPO run (same arguments).

    ``rank`` / ``world_size`` default to the initialised process group's (1 process without one);
    ``device`` should be the rank's (``DistContext.device``). Every rank must construct it, call
    ``train`` / ``resume`` / ``save_checkpoint`` the same way: they contain collectives.
    """

    def __init__(self, policy: nn.Module, make_envs: Callable[[int], Any], cfg: PPOConfig,
                 *args: Any, rank: int | None = None, world_size: int | None = None,
                 **kwargs: Any):
        initialised = dist.is_available() and dist.is_initialized()
        if world_size is None:
            world_size = dist.get_world_size() if initialised else 1
        if rank is None:
            rank = dist.get_rank() if initialised else 0
        if world_size > 1:
            if not initialised:
                raise Ask4HelpError("DistributedPPOTrainer with world_size > 1 needs an "
                                    "initialised process group (call init_distributed())")
            if (rank, world_size) != (dist.get_rank(), dist.get_world_size()):
                raise Ask4HelpError(f"rank/world_size {rank}/{world_size} do not match the process "
                                    f"group's {dist.get_rank()}/{dist.get_world_size()}")
        super().__init__(policy, make_envs, cfg, *args, rank=rank, world_size=world_size, **kwargs)
        self.is_distributed = world_size > 1
        if self.is_distributed:
            # rank 0's out_dir everywhere: ranks > 0 add their state files to its checkpoints
            box = [str(self.out_dir) if self.out_dir is not None else None]
            dist.broadcast_object_list(box, src=0)
            self.out_dir = Path(box[0]) if box[0] is not None else None
            self.broadcast_parameters()

    # ----------------------------------------------------------------- collectives
    def broadcast_parameters(self) -> None:
        """Copy rank 0's parameters and buffers (and any extra ``params``) to every rank."""
        seen: dict[int, torch.Tensor] = {}
        for t in [*self.policy.parameters(), *self.policy.buffers(), *self.params]:
            seen.setdefault(id(t), t)
        broadcast_tensors([t.data for t in seen.values()], src=0)

    def _reduce_gradients(self) -> None:
        if self.is_distributed:
            all_reduce_gradients(self.params, self.world_size)

    def _all_true(self, ok: bool) -> bool:
        """True on every rank iff ``ok`` on every rank (lets a failing rank stop the others)."""
        flag = torch.tensor([1.0 if ok else 0.0], device=self.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
        return bool(flag.item() > 0)

    def _mean_kl(self, epoch_kl: list[float]) -> float:
        if not self.is_distributed:
            return super()._mean_kl(epoch_kl)
        t = torch.tensor([float(np.mean(epoch_kl))], dtype=torch.float64, device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return float(t.item()) / self.world_size

    def _update_stats(self, train_stats: dict[str, float]) -> dict[str, float]:
        if not self.is_distributed:
            return super()._update_stats(train_stats)
        local = {"train": train_stats, "episodes": self.window.episodes,
                 "window": {k: (float(np.sum(v)), len(v)) for k, v in self.window.values.items()}}
        gathered: list[Any] = [None] * self.world_size
        dist.all_gather_object(gathered, local)
        stats: dict[str, float] = {}
        for k in train_stats:  # the same keys on every rank
            vals = [g["train"][k] for g in gathered if np.isfinite(g["train"].get(k, np.nan))]
            stats[k] = float(np.mean(vals)) if vals else float("nan")
        sums: dict[str, list[float]] = {}
        for g in gathered:
            for k, (s, n) in g["window"].items():
                acc = sums.setdefault(k, [0.0, 0])
                acc[0] += s
                acc[1] += n
        stats.update({f"episode/{k}": s / n for k, (s, n) in sums.items() if n})
        stats["episode/count"] = sum(g["episodes"] for g in gathered)
        return stats

    # ----------------------------------------------------------------- checkpoints
    def save_checkpoint(self, path: str | os.PathLike) -> Path:
        """Collective: rank 0 writes the directory, then each rank ``r > 0`` its state file."""
        if not self.is_distributed:
            return super().save_checkpoint(path)
        path = Path(path)
        error: BaseException | None = None
        if self.is_main:
            try:
                super().save_checkpoint(path)
            except BaseException as e:  # noqa: BLE001 - re-raised below, after telling the others
                error = e
        if not self._all_true(error is None):
            if error is not None:
                raise error
            raise CheckpointError(f"rank 0 failed to write checkpoint {path}")
        if not self.is_main:
            try:
                tensors, meta = self._trainer_state()
                tensors = {k: v for k, v in tensors.items() if not k.startswith("optim/")}
                meta["extra"].pop("optim_param_groups", None)
                save_checkpoint(path / rank_state_file(self.rank), tensors, meta)
            except BaseException as e:  # noqa: BLE001
                error = e
        if not self._all_true(error is None):
            if error is not None:
                raise error
            raise CheckpointError(f"another rank failed to write its state into {path}")
        return path

    def _find_checkpoint(self, path: Path | None) -> Path:
        path = path if path is not None else self.out_dir
        if path is None:
            raise CheckpointError("resume() needs a path when the trainer has no out_dir")
        if (path / TRAINER_STATE_FILE).is_file():
            ckpt = path
        else:
            dirs = checkpoint_dirs(path, [MODEL_FILE, *(rank_state_file(r) for r in range(self.world_size))])
            if not dirs:
                raise CheckpointError(f"no complete {self.world_size}-rank checkpoint to resume "
                                      f"from in {path}")
            ckpt, _ = first_readable(dirs, lambda d: _read_all_ranks(d, self.world_size), path)
        meta = read_checkpoint_meta(ckpt / TRAINER_STATE_FILE)
        saved = meta.get("extra", {}).get("world_size", 1)
        if saved != self.world_size:
            raise CheckpointError(f"checkpoint {ckpt} was written by {saved} rank(s), this run has "
                                  f"{self.world_size}: resume with the same world size")
        if not is_complete_checkpoint(ckpt, self.world_size):
            raise CheckpointError(f"checkpoint {ckpt} lacks some ranks' "
                                  "trainer_state_rank*.safetensors")
        return ckpt

    def resume(self, path: str | os.PathLike | None = None) -> Path:
        """Collective: every rank loads the model/optimizer of the checkpoint rank 0 picks and
        its own rollout/env/RNG state."""
        if not self.is_distributed:
            return super().resume(path)
        box: list[Any] = [None, None]
        if self.is_main:
            try:
                box[0] = str(self._find_checkpoint(Path(path) if path is not None else None))
            except CheckpointError as e:
                box[1] = str(e)
        dist.broadcast_object_list(box, src=0)
        if box[1] is not None:
            raise CheckpointError(box[1])
        ckpt = Path(box[0])
        error: BaseException | None = None
        try:
            super().resume(ckpt)
        except BaseException as e:  # noqa: BLE001
            error = e
        if not self._all_true(error is None):
            if error is not None:
                raise error
            raise CheckpointError(f"another rank failed to resume from {ckpt}")
        return ckpt

    def _load_trainer_state(self, path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        if self.is_distributed and not self.is_main:
            own, own_meta = load_checkpoint(path / rank_state_file(self.rank),
                                            expect_kind=TRAINER_STATE_KIND)
            extra = own_meta.get("extra", {})
            if own_meta.get("steps") != meta.get("steps") or extra.get("rank") != self.rank:
                raise CheckpointError(f"{path / rank_state_file(self.rank)} does not belong to "
                                      f"rank {self.rank} at step {meta.get('steps')}")
            tensors, meta = own, own_meta
        super()._load_trainer_state(path, tensors, meta)


def make_trainer(ctx: DistContext, policy: nn.Module, make_envs: Callable[[int], Any],
                 cfg: PPOConfig, **kwargs: Any) -> PPOTrainer:
    """The trainer for this process: :class:`DistributedPPOTrainer` under a process group, a plain
    :class:`PPOTrainer` otherwise. ``kwargs`` are PPOTrainer's (``device`` defaults to
    ``ctx.device``)."""
    kwargs.setdefault("device", ctx.device)
    if ctx.is_distributed:
        return DistributedPPOTrainer(policy, make_envs, cfg, rank=ctx.rank,
                                     world_size=ctx.world_size, **kwargs)
    return PPOTrainer(policy, make_envs, cfg, **kwargs)


__all__ = [
    "DistContext",
    "DistributedPPOTrainer",
    "all_reduce_gradients",
    "broadcast_tensors",
    "cleanup",
    "init_distributed",
    "is_complete_checkpoint",
    "latest_complete_checkpoint",
    "make_trainer",
    "rank_state_file",
]
