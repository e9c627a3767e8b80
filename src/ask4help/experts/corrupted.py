"""The corrupted expert CE-eps (paper Sec. 4.3.3): with probability eps, a uniformly random
non-End action instead of the wrapped expert's (its own seeded RNG)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ask4help.errors import InvalidValueError
from ask4help.experts.base import Expert


class CorruptedExpert(Expert):
    name = "corrupted"

    def __init__(self, expert: Expert, eps: float, non_end_actions=(0, 1, 2), seed: int = 0):
        if not 0.0 <= eps <= 1.0:
            raise InvalidValueError(f"--expert-eps must be in [0, 1], got {eps}")
        self.expert, self.eps = expert, eps
        self.non_end_actions = np.asarray(non_end_actions)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)
        self.expert.seed(seed)

    def act(self, env: gym.Env) -> int:
        if self.rng.random() < self.eps:
            return int(self.rng.choice(self.non_end_actions))
        return self.expert.act(env)
