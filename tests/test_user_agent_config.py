"""A user's task with its own built-in agent (``AgentSpec``) and the agent's own config class:
``train-agent`` builds it as documented (``build(env, cfg)``), records that config in the
checkpoint, and every command rebuilds the agent from it (issue 41, item 2)."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from ask4help.checkpoint import read_checkpoint_meta

USER_MODULE = textwrap.dedent('''
    """A corridor walked to its right end (0 left, 1 right, 2 done), with a trainable agent."""
    from dataclasses import dataclass

    import gymnasium as gym
    import numpy as np
    import torch
    from gymnasium import spaces

    from ask4help import AgentSpec, Task
    from ask4help.agents.gru_actor_critic import GRUActorCritic
    from ask4help.experts.base import Expert

    N = 5
    BUILT = []  # the (env, cfg) of every build call


    class Corridor(gym.Env):
        def __init__(self):
            self.max_steps = 20
            self.observation_space = spaces.Dict({"pos": spaces.Box(0, 1, (N,), np.float32)})
            self.action_space = spaces.Discrete(3)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.pos, self.t = 0, 0
            return self._obs(), {}

        def _obs(self):
            o = np.zeros(N, np.float32)
            o[self.pos] = 1
            return {"pos": o}

        def step(self, a):
            self.t += 1
            if a == 2:
                done = self.pos == N - 1
                return self._obs(), float(done), True, False, {"success": done}
            self.pos = min(max(self.pos + (1 if a == 1 else -1), 0), N - 1)
            return self._obs(), 0.0, False, self.t >= self.max_steps, {"success": False} if self.t >= 20 else {}

        def get_state(self):
            return {"pos": self.pos, "t": self.t}

        def set_state(self, s):
            self.pos, self.t = s["pos"], s["t"]


    class GoRight(Expert):
        def act(self, env):
            return 2 if env.unwrapped.pos == N - 1 else 1


    @dataclass(frozen=True)
    class CorridorAgentConfig:
        hidden_size: int = 12
        feature_size: int = 6


    class CorridorAgent(GRUActorCritic):
        def __init__(self, cfg: CorridorAgentConfig):
            super().__init__()
            self.cfg, self.num_actions, self.belief_size = cfg, 3, cfg.hidden_size
            self.fc = torch.nn.Linear(N, cfg.feature_size)
            self.build_core(cfg.feature_size, cfg.hidden_size, 3)

        def encode(self, obs):
            return torch.relu(self.fc(obs["pos"].float()))


    def build(env, cfg):
        BUILT.append((type(env).__name__, cfg))
        return CorridorAgent(cfg)


    TASK = Task(name="corridor-own-agent", make_env=lambda split, seed: Corridor(), make_expert=GoRight,
                splits=("train-agent", "train-ask", "val"),
                agent=AgentSpec(build=build, config=CorridorAgentConfig))
''')


@pytest.fixture
def in_user_dir(tmp_path, monkeypatch):
    (tmp_path / "owncorridor.py").write_text(USER_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("owncorridor", None)


@pytest.mark.slow
def test_train_agent_builds_records_and_reloads_the_users_agent_config(in_user_dir, run_cli):
    code, _, err = run_cli(
        "train-agent", "--task", "owncorridor:TASK", "--steps", "512", "--envs", "4", "--out", "run", "--no-progress"
    )
    assert code == 0, err
    import owncorridor

    # built as documented, with an instance of the task's own config class, never ObjectNav's
    assert owncorridor.BUILT and all(type(cfg) is owncorridor.CorridorAgentConfig for _, cfg in owncorridor.BUILT)
    meta = read_checkpoint_meta(in_user_dir / "run" / "model.safetensors")
    assert meta["model_config"] == {"hidden_size": 12, "feature_size": 6}
    # every command rebuilds the agent from that record
    code, out, err = run_cli(
        "evaluate", "--task", "owncorridor:TASK", "--agent", "run/model.safetensors", "--helper", "expert",
        "--split", "val", "--episodes", "4", "--json",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["success"] == 1.0
    # DAgger builds the same agent, from the same config class, and records it too
    owncorridor.BUILT.clear()
    code, _, err = run_cli(
        "train-agent", "--task", "owncorridor:TASK", "--algo", "dagger", "--steps", "256", "--envs", "4",
        "--out", "dagger", "--no-progress",
    )  # fmt: skip
    assert code == 0, err
    assert owncorridor.BUILT and all(type(cfg) is owncorridor.CorridorAgentConfig for _, cfg in owncorridor.BUILT)
    assert read_checkpoint_meta(in_user_dir / "dagger" / "model.safetensors")["model_config"] == meta["model_config"]
