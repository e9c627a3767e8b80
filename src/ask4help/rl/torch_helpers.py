"""The torch set-up every trainer here shares (PPO's, DAgger's): seeding, Adam, observations as tensors."""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from ask4help.errors import Ask4HelpError


def make_adam(params, lr: float, eps: float = 1e-8) -> torch.optim.Adam:
    """Adam with torch's fused kernel where it has one for these tensors (CPU since torch 2.4,
    CUDA): one call per step instead of ~10 ops per parameter tensor (measured: 169 against 581 us
    per step for the Ask4Help policy's 18 tensors on CPU). The same update to float rounding;
    the for-loop implementation otherwise."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, eps=eps)


def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global RNG and torch."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def default_obs_to_tensor(obs: Any, device: torch.device | str) -> dict[str, torch.Tensor]:
    """numpy batch -> dict of tensors ``(B, ...)``, dtypes kept (the policy casts as it likes)."""
    if not isinstance(obs, Mapping):
        obs = {"obs": obs}
    out = {}
    for k, v in obs.items():
        v = np.asarray(v)
        if v.dtype.kind in "USO":  # a text mission, say: the policy needs its own obs_to_tensor
            raise Ask4HelpError(
                f"observation {k!r} ({v.dtype}) cannot become a tensor: pass PPOTrainer an "
                "obs_to_tensor that turns it into numbers (or drop it with a wrapper)"
            )
        out[k] = torch.as_tensor(v, device=device)
    return out


__all__ = ["default_obs_to_tensor", "make_adam", "seed_everything"]
