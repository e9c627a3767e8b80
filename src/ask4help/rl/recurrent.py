"""A GRU that resets its hidden state at episode starts, for (T, B) rollouts."""

from __future__ import annotations

import torch
from torch import nn


def masked_gru(gru: nn.GRU, x: torch.Tensor, state: torch.Tensor,
               episode_start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Run ``gru`` over ``x`` (T, B, F) from ``state`` (L, B, H), zeroing the state of env ``b``
    before step ``t`` wherever ``episode_start[t, b]`` is 1.

    Fast path: when no episode starts after t=0 (always true for T=1 acting), the whole sequence
    is one ``nn.GRU`` call. Otherwise the sequence is cut at every time step where SOME env starts
    an episode and each piece is one call (the loop is over T only; B stays vectorised).
    Returns ``(out (T, B, H), new_state (L, B, H))``.
    """
    if gru.batch_first:
        raise ValueError("masked_gru expects a time-major GRU (batch_first=False)")
    if x.dim() != 3 or episode_start.shape != x.shape[:2]:
        raise ValueError(f"masked_gru: x must be (T, B, F) and episode_start (T, B); "
                         f"got {tuple(x.shape)} and {tuple(episode_start.shape)}")
    keep = 1.0 - episode_start.to(dtype=state.dtype)  # (T, B)
    T = x.shape[0]
    starts = episode_start[1:].reshape(T - 1, -1).any(dim=1) if T > 1 else None
    if starts is None or not bool(starts.any()):
        return gru(x, state * keep[0].view(1, -1, 1))
    cuts = [0] + (torch.nonzero(starts).flatten() + 1).tolist() + [T]
    outs = []
    h = state
    for a, b in zip(cuts[:-1], cuts[1:]):
        out, h = gru(x[a:b], h * keep[a].view(1, -1, 1))
        outs.append(out)
    return torch.cat(outs, dim=0), h


__all__ = ["masked_gru"]
