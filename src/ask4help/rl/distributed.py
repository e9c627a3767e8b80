"""DD-PPO: synchronous data-parallel PPO over processes and machines (``torch.distributed``).

Every rank (one process, usually one GPU) runs its own :class:`~ask4help.rl.ppo.PPOTrainer` loop
over its own ``cfg.num_envs`` envs, given a :class:`~ask4help.rl.collective.TorchDistributed`
collective; the ranks only meet in its collectives, so a run with ``W`` ranks is PPO with
``W * num_envs`` envs (``cfg.total_steps`` counts the frames of all ranks). This module joins the
process group and builds that trainer; the collectives are in :mod:`ask4help.rl.collective`, the
checkpoint files in :mod:`ask4help.rl.trainer_state`.

- Construction broadcasts rank 0's parameters and buffers, so every rank starts identical.
- Every gradient step all-reduces the gradients of ``trainer.params`` as one flat buffer per dtype
  (in practice one buffer) and divides by ``W`` (a parameter whose grad is None on a rank counts
  as zeros there; one that is None on every rank stays None, as in a single process). Clipping
  and the Adam step then run on identical gradients, so the weights stay bit-identical.
- Seeding: rank ``r`` seeds torch/numpy/random and its sampling generator with ``cfg.seed + r``
  and resets its envs with ``cfg.seed + r * num_envs`` (gymnasium gives sub-env ``i`` the seed
  ``+ i``), so no two envs of the run share a seed.
- Advantages are normalised with the statistics of every rank's entries (per minibatch, or per
  reward configuration over the rollout): exactly the statistics of one run over all envs.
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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from ask4help.errors import Ask4HelpError
from ask4help.rl.collective import Local, TorchDistributed
from ask4help.rl.ppo import Placement, PPOConfig, PPOTrainer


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


def init_distributed(
    backend: str | None = None, device: str | torch.device | None = None, timeout: datetime.timedelta | None = None
) -> DistContext:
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
        raise Ask4HelpError(
            f"WORLD_SIZE={world_size} but {', '.join(missing)} not set: launch "
            "with torchrun (see ask4help.rl.distributed)"
        )
    kwargs: dict[str, Any] = {}
    if timeout is not None:
        kwargs["timeout"] = timeout
    if backend == "nccl":
        kwargs["device_id"] = device
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world_size, **kwargs)
    return DistContext(rank, world_size, local_rank, device, backend, True)


def cleanup() -> None:
    """Destroy the process group (if any)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def make_trainer(
    ctx: DistContext, policy: nn.Module, make_envs: Callable[[int], Any], cfg: PPOConfig, **kwargs: Any
) -> PPOTrainer:
    """The trainer for this process: a :class:`PPOTrainer` with the :class:`TorchDistributed`
    collective under a process group, with :class:`Local` otherwise. ``kwargs`` are PPOTrainer's
    (a ``placement``'s device only: its default is ``ctx.device``). Every rank must build it and call
    ``train`` / ``resume`` / ``save_checkpoint`` the same way: they contain collectives."""
    device = kwargs.pop("placement", Placement(ctx.device)).device
    if ctx.is_distributed:
        if (ctx.rank, ctx.world_size) != (dist.get_rank(), dist.get_world_size()):
            raise Ask4HelpError(
                f"rank/world_size {ctx.rank}/{ctx.world_size} do not match the process "
                f"group's {dist.get_rank()}/{dist.get_world_size()}"
            )
        collective = TorchDistributed(device)
    else:
        collective = Local()
    return PPOTrainer(policy, make_envs, cfg, placement=Placement(device, collective), **kwargs)


__all__ = ["DistContext", "cleanup", "init_distributed", "make_trainer"]
