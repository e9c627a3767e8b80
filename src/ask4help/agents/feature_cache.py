"""A frozen agent's encoder features per observation, computed once and looked up after.

In a static world (ObjectNav: the scene never changes) an observation is fixed by a small
integer: the pose and the target. A frozen agent's encoder is a fixed function of the
observation, so its features are too; a batched engine that names each observation by such an id
(``observation_ids()``, ``num_observation_ids``, ``observations_of(ids)``) lets the help loop look
the features up instead of running the encoder (its convolutions were about 90% of the frozen
agent's step at 16-256 envs, measured on the shipped ObjectNav agent).

**Deterministic, whatever the visiting order.** CPU kernels round differently at different batch
sizes (measured: up to 2e-5 between one row encoded alone and in a batch of 64), so the features
are computed in fixed blocks of ``block`` consecutive ids, always the whole block in one call: a
block's features are the same whichever env first needed them and whenever, so a run and its
resume, or two runs with the same seed, see the same features. They differ from encoding the
whole env batch at once (the reference engine) by that rounding only; ``feature_cache=False`` on
the batched engine gives the reference's bits.

Memory: ``num_observation_ids x feature size`` floats are reserved (``torch.empty``; the OS backs
only the blocks written), e.g. 7,260 poses x 12 categories x 136 floats = 47 MB of address space
for ObjectNav's 15 train-ask scenes.

No library does this (it is a memo table over a task-defined id space); it is small on purpose.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

DEFAULT_BLOCK = 192  # 48 neighbouring ObjectNav cells x 4 headings, for one target


class EncoderFeatureCache:
    def __init__(
        self,
        encode: Callable[[dict[str, torch.Tensor]], torch.Tensor],
        observations_of: Callable[[np.ndarray], dict[str, np.ndarray]],
        obs_to_tensor: Callable,
        num_ids: int,
        device: torch.device | str = "cpu",
        block: int = DEFAULT_BLOCK,
    ):
        if num_ids < 1 or block < 1:
            raise ValueError(f"EncoderFeatureCache needs num_ids >= 1 and block >= 1, got {num_ids}, {block}")
        self.encode, self.observations_of, self.obs_to_tensor = encode, observations_of, obs_to_tensor
        self.num_ids, self.block, self.device = int(num_ids), int(block), torch.device(device)
        self.filled = np.zeros(-(-self.num_ids // self.block), dtype=bool)
        self.table: torch.Tensor | None = None
        self.blocks_encoded = 0

    @torch.no_grad()
    def features(self, ids: np.ndarray) -> torch.Tensor:
        """(N, F) features of the observations ``ids`` (N,)."""
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_ids):
            raise ValueError(f"observation ids must be in 0..{self.num_ids - 1}")
        blocks = np.unique(ids // self.block)
        for b in blocks[~self.filled[blocks]].tolist():  # once per block over the whole run
            lo, hi = b * self.block, min((b + 1) * self.block, self.num_ids)
            obs = {
                k: v.to(self.device) for k, v in self.obs_to_tensor(self.observations_of(np.arange(lo, hi))).items()
            }
            f = self.encode(obs)
            if self.table is None:
                self.table = torch.empty((self.num_ids, f.shape[1]), dtype=f.dtype, device=self.device)
            self.table[lo:hi] = f
            self.filled[b] = True
            self.blocks_encoded += 1
        return self.table[torch.as_tensor(ids, device=self.device)]


def engine_offers_ids(engine) -> bool:
    return all(hasattr(engine, a) for a in ("observation_ids", "observations_of", "num_observation_ids"))


def agent_splits_encoder(agent) -> bool:
    return callable(getattr(agent, "encode", None)) and callable(getattr(agent, "step_features", None))


__all__ = ["DEFAULT_BLOCK", "EncoderFeatureCache", "agent_splits_encoder", "engine_offers_ids"]
