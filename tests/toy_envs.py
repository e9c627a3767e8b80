"""Tiny environments and policies for the PPO / checkpoint tests.

- ``MemoryEnv``: a cue is shown at t=0 only, then blank observations; at the step flagged
  ``last`` the agent must pick the cued action (reward 1, ``success`` metric). Needs memory.
- ``BanditEnv``: one-step contextual bandit (action must equal the context). No memory needed.
- ``ScaledBanditEnv``: two bandits in one env, told apart by the ``group`` input and their own cue
  values; group 0 pays ``small`` for the right action, group 1 pays 1 (the per-group advantage
  normalisation test).
- ``BoundaryEnv``: deterministic rewards 1, 2, ..., ``length``; episodes alternate between
  termination and truncation (or always one of them), for checking GAE at episode boundaries.

All implement ``get_state()`` / ``set_state(state)`` with JSON-able dicts (incl. the RNG), so the
trainer can resume them exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from ask4help.rl.ppo import RecurrentActorCritic
from ask4help.rl.recurrent import masked_gru


class _StatefulEnv(gym.Env):
    """JSON get_state/set_state: the RNG state plus the attributes named in ``_state_keys``."""

    _state_keys: tuple[str, ...] = ()

    def get_state(self) -> dict:
        s = {k: getattr(self, k) for k in self._state_keys}
        s["rng"] = self.np_random.bit_generator.state
        return s

    def set_state(self, state: dict) -> None:
        for k in self._state_keys:
            setattr(self, k, state[k])
        self.np_random.bit_generator.state = state["rng"]


class MemoryEnv(_StatefulEnv):
    _state_keys = ("cue", "t", "length")

    def __init__(self, num_cues: int = 2, min_len: int = 3, max_len: int = 3):
        self.num_cues, self.min_len, self.max_len = num_cues, min_len, max_len
        self.observation_space = spaces.Dict({
            "cue": spaces.Box(0, num_cues, shape=(1,), dtype=np.uint8),  # 0 = blank
            "last": spaces.Box(0, 1, shape=(1,), dtype=np.uint8),
        })
        self.action_space = spaces.Discrete(num_cues)
        self.cue = self.t = self.length = 0

    def _obs(self):
        cue = self.cue + 1 if self.t == 0 else 0
        return {"cue": np.array([cue], dtype=np.uint8),
                "last": np.array([self.t == self.length - 1], dtype=np.uint8)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue = int(self.np_random.integers(self.num_cues))
        self.length = int(self.np_random.integers(self.min_len, self.max_len + 1))
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        if self.t == self.length - 1:
            success = float(int(action) == self.cue)
            self.t += 1
            return self._obs(), success, True, False, {"episode_metrics": {"success": success}}
        self.t += 1
        return self._obs(), 0.0, False, False, {}


class BanditEnv(_StatefulEnv):
    _state_keys = ("ctx",)

    def __init__(self, n: int = 3):
        self.n = n
        self.observation_space = spaces.Dict({"cue": spaces.Box(0, n, shape=(1,), dtype=np.uint8),
                                              "last": spaces.Box(0, 1, shape=(1,), dtype=np.uint8)})
        self.action_space = spaces.Discrete(n)
        self.ctx = 0

    def _obs(self):
        return {"cue": np.array([self.ctx + 1], dtype=np.uint8), "last": np.ones(1, dtype=np.uint8)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.ctx = int(self.np_random.integers(self.n))
        return self._obs(), {}

    def step(self, action):
        success = float(int(action) == self.ctx)
        return self._obs(), success, True, False, {"episode_metrics": {"success": success}}


class ScaledBanditEnv(_StatefulEnv):
    _state_keys = ("ctx", "group")

    def __init__(self, n: int = 3, small: float = 1e-3):
        self.n, self.small = n, small
        self.observation_space = spaces.Dict({"cue": spaces.Box(0, 2 * n, shape=(1,), dtype=np.uint8),
                                              "group": spaces.Box(0, 1, shape=(1,), dtype=np.uint8)})
        self.action_space = spaces.Discrete(n)
        self.ctx = self.group = 0

    def _obs(self):
        cue = 1 + self.ctx + self.n * self.group
        return {"cue": np.array([cue], dtype=np.uint8), "group": np.array([self.group], dtype=np.uint8)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.ctx = int(self.np_random.integers(self.n))
        self.group = int(self.np_random.integers(2))
        return self._obs(), {}

    def step(self, action):
        success = float(int(action) == self.ctx)
        reward = success * (self.small if self.group == 0 else 1.0)
        return self._obs(), reward, True, False, {"episode_metrics": {f"success_group{self.group}": success}}


class BoundaryEnv(_StatefulEnv):
    """Rewards 1..length, obs ``t``; episode k ends by termination if ``ends[k % len(ends)]`` is
    "term", else by truncation. Actions are ignored."""

    _state_keys = ("t", "episode")

    def __init__(self, length: int = 3, ends: tuple[str, ...] = ("term", "trunc")):
        self.length, self.ends = length, ends
        self.observation_space = spaces.Dict({"t": spaces.Box(0, 1000, shape=(1,), dtype=np.int64)})
        self.action_space = spaces.Discrete(2)
        self.t = 0
        self.episode = -1

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.episode += 1
        return {"t": np.array([0], dtype=np.int64)}, {}

    def step(self, action):
        self.t += 1
        reward = float(self.t)
        end = self.t == self.length
        kind = self.ends[self.episode % len(self.ends)]
        info = {"episode_metrics": {f"end/{kind}": 1.0}} if end else {}
        return ({"t": np.array([self.t], dtype=np.int64)}, reward,
                end and kind == "term", end and kind == "trunc", info)


def make_vec(env_fn, num_envs: int, autoreset_mode: str = "NextStep"):
    """``make_envs(seed)`` factory for PPOTrainer over a SyncVectorEnv of ``env_fn()``."""
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    def make_envs(seed: int):
        return SyncVectorEnv([env_fn for _ in range(num_envs)],
                             autoreset_mode=AutoresetMode(autoreset_mode))

    return make_envs


class TinyGRUPolicy(RecurrentActorCritic):
    """One-hot every obs key -> (frozen-able) encoder -> GRU -> actor / critic heads."""

    def __init__(self, obs_sizes: dict[str, int], num_actions: int, hidden: int = 32,
                 num_layers: int = 1):
        super().__init__()
        self.obs_sizes = dict(obs_sizes)
        self.encoder = nn.Sequential(nn.Linear(sum(obs_sizes.values()), hidden), nn.Tanh())
        self.gru = nn.GRU(hidden, hidden, num_layers=num_layers)
        self.actor = nn.Linear(hidden, num_actions)
        self.critic = nn.Linear(hidden, 1)
        self.hidden, self.num_layers = hidden, num_layers

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(self.num_layers, batch_size, self.hidden)

    def forward(self, obs, state, episode_start):
        feats = [nn.functional.one_hot(obs[k][..., 0].long(), n).float()
                 for k, n in self.obs_sizes.items()]
        x = self.encoder(torch.cat(feats, dim=-1))
        out, state = masked_gru(self.gru, x, state, episode_start)
        return self.actor(out), self.critic(out).squeeze(-1), state


class ValuePolicy(RecurrentActorCritic):
    """Uniform logits and V(obs) = 10 * t + 1: known values for checking GAE by hand."""

    def __init__(self):
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(1))

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(1, batch_size, 1)

    def forward(self, obs, state, episode_start):
        t = obs["t"][..., 0].float()
        return (torch.zeros((*t.shape, 2)) + 0 * self.dummy, 10 * t + 1 + 0 * self.dummy,
                state)
