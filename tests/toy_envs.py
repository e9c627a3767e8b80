"""Tiny environments, policies and helpers shared by the tests (the fixtures are in ``conftest.py``).

- ``MemoryEnv``: a cue is shown at t=0 only, then blank observations; at the step flagged
  ``last`` the agent must pick the cued action (reward 1, ``success`` metric). Needs memory.
- ``BanditEnv``: one-step contextual bandit (action must equal the context). No memory needed.
- ``ScaledBanditEnv``: two bandits in one env, told apart by the ``group`` input and their own cue
  values; group 0 pays ``small`` for the right action, group 1 pays 1 (the per-group advantage
  normalisation test).
- ``BoundaryEnv``: deterministic rewards 1, 2, ..., ``length``; episodes alternate between
  termination and truncation (or always one of them), for checking GAE at episode boundaries.

- ``Corridor``: a help task's world in miniature: start at 0, RIGHT moves one cell, DONE ends the
  episode (success at the goal ``G``), ``H`` steps at most; ``WalkRight`` is its expert and
  ``BareCorridor`` the same world without ``get_state`` / ``set_state`` (what the oracle refuses).

All but ``BareCorridor`` implement ``get_state()`` / ``set_state(state)`` with JSON-able dicts (the
first four incl. the RNG), so the trainer can resume them exactly.

``untrained_agent`` builds a task's agent from a torch seed; ``policy_weights`` / ``same_weights``
compare trained weights (of trainers or checkpoint files); ``killed_copy`` makes a run directory
look killed after one of its checkpoints.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from ask4help.experts.base import Expert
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
        self.observation_space = spaces.Dict(
            {
                "cue": spaces.Box(0, num_cues, shape=(1,), dtype=np.uint8),  # 0 = blank
                "last": spaces.Box(0, 1, shape=(1,), dtype=np.uint8),
            }
        )
        self.action_space = spaces.Discrete(num_cues)
        self.cue = self.t = self.length = 0

    def _obs(self):
        cue = self.cue + 1 if self.t == 0 else 0
        return {"cue": np.array([cue], dtype=np.uint8), "last": np.array([self.t == self.length - 1], dtype=np.uint8)}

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
        self.observation_space = spaces.Dict(
            {"cue": spaces.Box(0, n, shape=(1,), dtype=np.uint8), "last": spaces.Box(0, 1, shape=(1,), dtype=np.uint8)}
        )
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
        self.observation_space = spaces.Dict(
            {
                "cue": spaces.Box(0, 2 * n, shape=(1,), dtype=np.uint8),
                "group": spaces.Box(0, 1, shape=(1,), dtype=np.uint8),
            }
        )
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
        return (
            {"t": np.array([self.t], dtype=np.int64)},
            reward,
            end and kind == "term",
            end and kind == "trunc",
            info,
        )


G, H = 6, 20  # the corridor's goal cell, its step limit
RIGHT, STAY, DONE = 0, 1, 2


class Corridor(gym.Env):
    """Start at 0; RIGHT moves one cell, STAY stays, DONE ends (success at the goal), H steps at most."""

    def __init__(self):
        self.max_steps = H
        self.observation_space = spaces.Dict({"pos": spaces.Box(0, G, (1,), np.float32)})
        self.action_space = spaces.Discrete(3)
        self.pos = self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = 0, 0
        return self._obs(), {}

    def _obs(self):
        return {"pos": np.array([self.pos], np.float32)}

    def step(self, a):
        self.t += 1
        if a == DONE:
            return self._obs(), 0.0, True, False, {"success": self.pos == G, "shortest_path_length": G + 1}
        if a == RIGHT:
            self.pos = min(self.pos + 1, G)
        return self._obs(), 0.0, False, self.t >= H, {"success": False} if self.t >= H else {}

    def get_state(self):
        return {"pos": self.pos, "t": self.t}

    def set_state(self, s):
        self.pos, self.t = s["pos"], s["t"]


class BareCorridor(Corridor):
    """The corridor without ``get_state`` / ``set_state``."""

    get_state = None
    set_state = None


class WalkRight(Expert):
    """The corridor's expert: walks right, calls DONE at the goal."""

    def act(self, env):
        return DONE if env.unwrapped.pos == G else RIGHT


def untrained_agent(task_name: str = "objectnav-tiny", seed: int = 0):
    """The task's built-in agent as built from torch seed ``seed`` (never trained), frozen."""
    from ask4help.agents.base import freeze
    from ask4help.tasks import get_task

    task = get_task(task_name)
    torch.manual_seed(seed)
    return freeze(task.new_agent(task.env("val")))


def policy_weights(trainer) -> dict[str, torch.Tensor]:
    """A copy of the trainer's policy weights (later training does not change it)."""
    return {k: v.detach().clone() for k, v in trainer.policy.state_dict().items()}


def same_weights(a: dict[str, torch.Tensor] | Path, b: dict[str, torch.Tensor] | Path) -> bool:
    """The same tensor names, each bit-identical; ``a`` / ``b``: weights, or a checkpoint file's path."""
    from ask4help.checkpoint import load_checkpoint

    a, b = (load_checkpoint(w)[0] if isinstance(w, (str, Path)) else w for w in (a, b))
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def killed_copy(full: Path, dst: Path, keep_steps: int | None, keep_model: bool = False) -> Path:
    """A copy of run directory ``full`` as if killed right after its checkpoint at ``keep_steps``
    frames (``None``: after the last one): the later checkpoints and (unless ``keep_model``) the model
    removed."""
    shutil.copytree(full, dst)
    for d in (dst / "checkpoints").iterdir():
        if keep_steps is not None and int(d.name[5:]) > keep_steps:
            shutil.rmtree(d)
    if not keep_model:
        (dst / "model.safetensors").unlink()
    return dst


def make_vec(env_fn, num_envs: int, autoreset_mode: str = "NextStep"):
    """``make_envs(seed)`` factory for PPOTrainer over a SyncVectorEnv of ``env_fn()``."""
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    def make_envs(seed: int):
        return SyncVectorEnv([env_fn for _ in range(num_envs)], autoreset_mode=AutoresetMode(autoreset_mode))

    return make_envs


class TinyGRUPolicy(RecurrentActorCritic):
    """One-hot every obs key -> (frozen-able) encoder -> GRU -> actor / critic heads."""

    def __init__(self, obs_sizes: dict[str, int], num_actions: int, hidden: int = 32, num_layers: int = 1):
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
        feats = [nn.functional.one_hot(obs[k][..., 0].long(), n).float() for k, n in self.obs_sizes.items()]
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
        return (torch.zeros((*t.shape, 2)) + 0 * self.dummy, 10 * t + 1 + 0 * self.dummy, state)


def problem(setup, agent, **kw):
    """The :class:`ask4help.help.problem.HelpProblem` of ``setup``'s registered task (looked up by
    name, as a command resolves it at its edge), the frozen ``agent`` and ``kw``."""
    from ask4help.help.problem import HelpProblem
    from ask4help.tasks import get_task

    return HelpProblem(get_task(setup.task), setup, agent, **kw)


def warmed_cache(monkeypatch, owner, attr: str, task_name: str, engine: str) -> dict:
    """``owner.attr`` (an engine's per-process cache, emptied first) after ``warm_engine`` of the
    task's val split: nothing on the reference engine nor with a serial executor (asserted), then
    filled over two forked workers."""
    from ask4help.evaluation.executor import ForkedExecutor, SerialExecutor, warm_engine
    from ask4help.tasks import get_task

    monkeypatch.setattr(owner, attr, {})
    task = get_task(task_name)
    warm_engine(task, "val", "reference", ForkedExecutor(2))  # not on the batched engine: nothing
    warm_engine(task, "val", engine, SerialExecutor())  # one process builds as it goes: nothing
    assert getattr(owner, attr) == {}
    warm_engine(task, "val", engine, ForkedExecutor(2))
    return getattr(owner, attr)
