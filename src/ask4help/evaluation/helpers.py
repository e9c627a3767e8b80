"""Helpers: who acts at each step of the help loop (agent = 0, expert = 1).

Every helper sees the same thing at each step: the help loop (its agent logits, its per-episode
record of who acted), the Ask4Help observation batch, and which envs start an episode. The
baselines follow the paper's definitions (the official code has none of them):

* ``none``: the agent alone; ``expert``: the expert alone.
* ``nh`` Naive Helper: the expert acts with probability ``p`` at each step.
* ``mc`` Model Confusion (Chi et al. 2020): the expert acts when the agent's top two action
  probabilities differ by less than ``eps``.
* ``mn`` heuristic: ``M`` agent steps, then ``N`` expert steps, then the episode ends.
* ``ask4help``: the learned policy at reward configuration ``i`` (sampled decisions, as in the
  official evaluation).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch

from ask4help.errors import InvalidValueError
from ask4help.help.loop import AGENT, EXPERT, HelpVectorEnv


class Helper(ABC):
    name: str = "helper"
    step_limit: int | None = None  # a helper may end episodes early (the M x N heuristic)

    def reset(self, num_envs: int, seed: int) -> None:  # noqa: B027 - optional
        """Start a fresh evaluation over ``num_envs`` envs."""

    @abstractmethod
    def decide(self, loop: HelpVectorEnv, obs: dict[str, np.ndarray], episode_start: np.ndarray) -> np.ndarray:
        """Help decisions (B,) for the current step: 0 = agent acts, 1 = expert acts."""


class NoHelp(Helper):
    name = "none"

    def decide(self, loop, obs, episode_start):
        return np.full(loop.num_envs, AGENT)


class ExpertOnly(Helper):
    name = "expert"

    def decide(self, loop, obs, episode_start):
        return np.full(loop.num_envs, EXPERT)


class NaiveHelper(Helper):
    name = "nh"

    def __init__(self, p: float):
        if not 0.0 <= p <= 1.0:
            raise InvalidValueError(f"--p must be in [0, 1], got {p}")
        self.p = p
        self.rng = np.random.default_rng(0)

    def reset(self, num_envs, seed):
        self.rng = np.random.default_rng(seed)

    def decide(self, loop, obs, episode_start):
        return (self.rng.random(loop.num_envs) < self.p).astype(np.int64)


class ModelConfusion(Helper):
    name = "mc"

    def __init__(self, eps: float):
        if not 0.0 <= eps <= 1.0:
            raise InvalidValueError(f"--eps must be in [0, 1], got {eps}")
        self.eps = eps

    def decide(self, loop, obs, episode_start):
        probs = torch.softmax(loop.agent_logits.double(), -1)
        top2 = probs.topk(2, dim=-1).values
        return ((top2[:, 0] - top2[:, 1]) < self.eps).numpy().astype(np.int64)


class HeuristicMN(Helper):
    name = "mn"

    def __init__(self, m: int, n: int):
        if m < 0 or n < 0 or m + n < 1:
            raise InvalidValueError(f"--m and --n must be >= 0 with m + n >= 1, got {m} and {n}")
        self.m, self.n = m, n
        self.step_limit = m + n

    def decide(self, loop, obs, episode_start):
        t = np.array([len(w) for w in loop.who])  # steps already taken this episode
        return (t >= self.m).astype(np.int64)


class Ask4HelpHelper(Helper):
    name = "ask4help"

    def __init__(self, policy, reward_config: int, deterministic: bool = False):
        self.policy = policy.eval()
        self.reward_config = reward_config
        self.deterministic = deterministic

    def reset(self, num_envs, seed):
        self.state = self.policy.initial_state(num_envs)
        self.gen = torch.Generator().manual_seed(seed)

    def decide(self, loop, obs, episode_start):
        tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
        ask, _, self.state = self.policy.decide(
            tensors, self.state, torch.as_tensor(episode_start), self.deterministic, self.gen
        )
        return ask.numpy().astype(np.int64)
