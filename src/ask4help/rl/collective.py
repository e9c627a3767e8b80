"""What the PPO loop asks of the other ranks of a run, injected into :class:`~ask4help.rl.ppo.PPOTrainer`.

The trainer is written once; whether it runs alone or as one rank of a DD-PPO run is decided by
the collective it is given:

- :class:`Local` (the default): one process; every operation is the identity.
- :class:`TorchDistributed`: one rank of a ``torch.distributed`` process group (gloo on CPU,
  NCCL on GPU); every operation is a collective that all ranks must call in the same order.

What a run needs from the others, and nothing else:

===============================  =================================================================
``broadcast_tensors(ts)``        rank 0's values everywhere (parameters at construction)
``broadcast_object(x)``          rank 0's picklable value (the run directory, the checkpoint chosen)
``reduce_gradients(params)``     ``p.grad <- mean over ranks`` (one flat all-reduce per dtype)
``all_sum(t)`` / ``all_max(t)``  a tensor summed / maximised over ranks (global advantage statistics)
``mean(x)``                      a float averaged over ranks (``target_kl`` early stopping)
``gather(x)``                    every rank's picklable value, in rank order (logged metrics)
``all_true(ok)``                 True everywhere iff True on every rank (a failing rank stops all)
===============================  =================================================================

With ``W`` ranks the gradients, the advantage statistics and the KL are those of one PPO run over
``W * num_envs`` envs, so the weights stay bit-identical on every rank.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from ask4help.errors import Ask4HelpError


class Local:
    """A run of one process: every collective is the identity."""

    rank = 0
    world_size = 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    def broadcast_tensors(self, tensors: Iterable[torch.Tensor]) -> None:
        pass

    def broadcast_object(self, obj: Any) -> Any:
        return obj

    def reduce_gradients(self, params: list[nn.Parameter]) -> None:
        pass

    def all_sum(self, t: torch.Tensor) -> torch.Tensor:
        return t

    def all_max(self, t: torch.Tensor) -> torch.Tensor:
        return t

    def mean(self, x: float) -> float:
        return x

    def gather(self, obj: Any) -> list[Any]:
        return [obj]

    def all_true(self, ok: bool) -> bool:
        return ok


class TorchDistributed(Local):
    """This process as one rank of the initialised ``torch.distributed`` process group."""

    def __init__(self, device: torch.device | str = "cpu"):
        if not (dist.is_available() and dist.is_initialized()):
            raise Ask4HelpError(
                "TorchDistributed needs an initialised process group (call "
                "ask4help.rl.distributed.init_distributed() under torchrun)"
            )
        self.rank, self.world_size = dist.get_rank(), dist.get_world_size()
        self.device = torch.device(device)

    def broadcast_tensors(self, tensors: Iterable[torch.Tensor]) -> None:
        broadcast_tensors(tensors, src=0)

    def broadcast_object(self, obj: Any) -> Any:
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def reduce_gradients(self, params: list[nn.Parameter]) -> None:
        all_reduce_gradients(params, self.world_size)

    def all_sum(self, t: torch.Tensor) -> torch.Tensor:
        t = t.clone()
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def all_max(self, t: torch.Tensor) -> torch.Tensor:
        t = t.clone()
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return t

    def mean(self, x: float) -> float:
        t = torch.tensor([x], dtype=torch.float64, device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return float(t.item()) / self.world_size

    def gather(self, obj: Any) -> list[Any]:
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def all_true(self, ok: bool) -> bool:
        flag = torch.tensor([1.0 if ok else 0.0], device=self.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
        return bool(flag.item() > 0)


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
            t.copy_(flat[offset : offset + t.numel()].view_as(t))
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
        flags = torch.tensor([p.grad is not None for p in group], dtype=group[0].dtype, device=group[0].device)
        flat = torch.cat(parts + [flags])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        n = flat.numel() - len(group)
        grads = flat[:n].div_(world_size)
        offset = 0
        for p, had in zip(group, (flat[n:] > 0).tolist()):
            g = grads[offset : offset + p.numel()].view_as(p)
            offset += p.numel()
            if not had:
                continue
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)


__all__ = ["Local", "TorchDistributed", "all_reduce_gradients", "broadcast_tensors"]
