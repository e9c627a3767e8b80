"""A GRU that resets its hidden state at episode starts, for (T, B) rollouts."""

from __future__ import annotations

import torch
from torch import nn

from ask4help.rl import gru_kernel


def masked_gru(
    gru: nn.GRU, x: torch.Tensor, state: torch.Tensor, episode_start: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run ``gru`` over ``x`` (T, B, F) from ``state`` (L, B, H), zeroing the state of env ``b``
    before step ``t`` wherever ``episode_start[t, b]`` is 1.

    Paths, in order: a float32 CPU sequence of more than one step (a training replay) of a
    one-layer GRU, or a one-step call inside :func:`ask4help.rl.gru_kernel.acting` (a trainer's
    rollout), runs on the compiled kernel of :mod:`ask4help.rl.gru_kernel` when it is built;
    when no episode starts after t=0 (always true for T=1 acting), the whole sequence is one
    ``nn.GRU`` call; a one-layer GRU is unrolled in torch (:func:`_unrolled_gru`); otherwise the
    sequence is cut at every time step where SOME env starts an episode and each piece is one
    call (the loop is over T only; B stays vectorised). All give the same values (to float
    rounding) and gradients. Returns ``(out (T, B, H), new_state (L, B, H))``.
    """
    if gru.batch_first:
        raise ValueError("masked_gru expects a time-major GRU (batch_first=False)")
    if x.dim() != 3 or episode_start.shape != x.shape[:2]:
        raise ValueError(
            f"masked_gru: x must be (T, B, F) and episode_start (T, B); "
            f"got {tuple(x.shape)} and {tuple(episode_start.shape)}"
        )
    keep = 1.0 - episode_start.to(dtype=state.dtype)  # (T, B)
    if gru_kernel.applies(x, state, gru) and gru_kernel.kernel() is not None:
        return gru_kernel.masked_gru_compiled(gru, x, state, keep)
    T = x.shape[0]
    starts = episode_start[1:].reshape(T - 1, -1).any(dim=1) if T > 1 else None
    if starts is None or not bool(starts.any()):
        return gru(x, state * keep[0].view(1, -1, 1))
    if gru.num_layers == 1 and not gru.bidirectional and gru.bias:
        return _unrolled_gru(gru, x, state, keep)
    cuts = [0] + (torch.nonzero(starts).flatten() + 1).tolist() + [T]
    outs = []
    h = state
    for a, b in zip(cuts[:-1], cuts[1:]):
        out, h = gru(x[a:b], h * keep[a].view(1, -1, 1))
        outs.append(out)
    return torch.cat(outs, dim=0), h


def _unrolled_gru(gru: nn.GRU, x: torch.Tensor, state: torch.Tensor, keep: torch.Tensor):
    """The same maths as a one-layer ``nn.GRU`` (its own weights), unrolled over time with the
    state masked at every step. The input projection is one matmul for all T steps; each step is
    one small matmul plus element-wise gates. Many short ``nn.GRU`` calls (one per episode
    boundary) cost far more on CPU, mostly in autograd overhead.

    The per-step slices of the input projection and of the mask come from ``unbind``: its backward
    stacks the T slice gradients once, where indexing (``gi_all[t]``) would make every step's
    backward write a zero tensor of the whole (T, B, 3H) projection (O(T^2) memory traffic;
    measured: 51% of the Ask4Help PPO update at 64 envs was that zero-filling). Same values."""
    gi_all = torch.nn.functional.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)  # (T, B, 3H)
    w_hh, b_hh = gru.weight_hh_l0, gru.bias_hh_l0
    h = state[0]
    outs = []
    for gi, k in zip(gi_all.unbind(0), keep.unsqueeze(-1).unbind(0)):
        h = h * k
        gh = torch.nn.functional.linear(h, w_hh, b_hh)
        i_r, i_z, i_n = gi.chunk(3, dim=-1)
        h_r, h_z, h_n = gh.chunk(3, dim=-1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        h = n + z * (h - n)  # = (1 - z) * n + z * h
        outs.append(h)
    return torch.stack(outs), h.unsqueeze(0)


__all__ = ["masked_gru"]
