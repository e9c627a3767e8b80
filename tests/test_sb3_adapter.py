"""sb3-contrib's RecurrentPPO as a frozen agent: the adapter's action distribution is the model's
own (to 1e-5, across episode resets), its beliefs are the actor LSTM's hidden state, and it runs
in the help loop. stable-baselines3 and sb3-contrib are in the test environment (the [sb3] extra)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from sb3_contrib import RecurrentPPO

from ask4help.agents.sb3 import RecurrentPPOAgent
from ask4help.config import HelpLoopConfig
from ask4help.experts.base import Expert
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.terms import EXPERT

pytestmark = pytest.mark.slow


class Walk(gym.Env):
    """Reach position 5 and say done (0 left, 1 right, 2 done); a Box and a Discrete observation."""

    def __init__(self):
        self.max_steps = 15
        self.observation_space = spaces.Dict({"pos": spaces.Box(0, 1, (6,), np.float32), "phase": spaces.Discrete(3)})
        self.action_space = spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = int(self.np_random.integers(0, 4)), 0
        return self._obs(), {}

    def _obs(self):
        o = np.zeros(6, np.float32)
        o[self.pos] = 1
        return {"pos": o, "phase": self.t % 3}

    def step(self, a):
        self.t += 1
        if a == 2:
            return self._obs(), float(self.pos == 5), True, False, {"success": self.pos == 5}
        self.pos = min(max(self.pos + (1 if a == 1 else -1), 0), 5)
        return self._obs(), 0.0, False, self.t >= self.max_steps, {"success": False}


class Right(Expert):
    def act(self, env):
        return 2 if env.unwrapped.pos == 5 else 1


def _model():
    model = RecurrentPPO(
        "MultiInputLstmPolicy",
        Walk(),
        n_steps=32,
        batch_size=32,
        seed=0,
        policy_kwargs={"lstm_hidden_size": 16, "n_lstm_layers": 2},
    )
    model.learn(64)  # a few updates: weights that are not the initial ones
    return model


def test_action_distribution_matches_the_models_own():
    model = _model()
    agent = RecurrentPPOAgent(model)
    assert agent.num_actions == 3 and agent.belief_size == 16
    assert not any(p.requires_grad for p in agent.parameters())
    rng = np.random.default_rng(0)
    B = 4
    state = agent.initial_state(B)
    ref = (torch.zeros(2, B, 16), torch.zeros(2, B, 16))
    for t in range(12):
        pos = np.eye(6, dtype=np.float32)[rng.integers(0, 6, B)]
        obs = {"pos": torch.as_tensor(pos), "phase": torch.as_tensor(rng.integers(0, 3, B))}
        start = torch.as_tensor(rng.random(B) < 0.3) if t else torch.ones(B, dtype=torch.bool)
        out = agent.step(obs, state, start)
        state = out.state
        with torch.no_grad():
            dist, ref = model.policy.get_distribution(
                model.policy.obs_to_tensor({"pos": pos, "phase": obs["phase"].numpy()})[0], ref, start.float()
            )
        np.testing.assert_allclose(torch.softmax(out.logits, -1).numpy(), dist.distribution.probs.numpy(), atol=1e-5)
        np.testing.assert_allclose(out.beliefs.numpy(), ref[0][-1].numpy(), atol=1e-5)


def test_runs_in_the_help_loop():
    agent = RecurrentPPOAgent(_model())
    loop = HelpVectorEnv(PerEnvEngine([Walk() for _ in range(3)], Right()), agent, loop=HelpLoopConfig())
    obs, _ = loop.reset(seed=0)
    assert obs["beliefs"].shape == (3, 16)
    successes = []
    for _ in range(60):
        obs, _, done, _, info = loop.step(np.full(3, EXPERT))
        if info:
            successes += list(info["episode_metrics"]["success"][info["_episode_metrics"]])
    assert successes and all(s == 1.0 for s in successes)  # the expert always succeeds
