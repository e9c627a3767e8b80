import os

import pytest
import torch

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
torch.set_num_threads(1)


@pytest.fixture
def run_cli(capsys):
    """Run the ``ask4help`` CLI in-process; returns (exit code, stdout, stderr)."""
    from ask4help.cli.app import main

    def run(*args: str):
        code = 0
        try:
            main(list(args))
        except SystemExit as e:
            code = e.code or 0
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.fixture(scope="session")
def engineless_task():
    """The name of a registered task without a batched engine (every built-in task has one): a
    corridor walked to its right end, for the refusals of ``--engine batched``."""
    import gymnasium as gym
    import numpy as np

    from ask4help.experts.base import Expert
    from ask4help.tasks import Task, register_task

    class Corridor(gym.Env):
        observation_space = gym.spaces.Box(0, 4, (1,), dtype=np.float32)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = 0
            return np.zeros(1, dtype=np.float32), {}

        def step(self, action):
            self.x += 1 if int(action) == 1 else 0
            done = self.x >= 4
            return np.array([self.x], dtype=np.float32), float(done), done, False, {"success": done}

    class GoRight(Expert):
        def act(self, env) -> int:
            return 1

    register_task(Task(name="corridor-no-engine", make_env=lambda split, seed: Corridor(), make_expert=GoRight))
    return "corridor-no-engine"


@pytest.fixture(scope="session")
def seedless_engine_task():
    """A registered task whose batched engine plays fixed episodes only, not reset seeds
    (``EngineSpec.plays_seeds`` off): rearrangement-tiny under another name."""
    from dataclasses import replace

    from ask4help.tasks import get_task, register_task

    register_task(replace(get_task("rearrangement-tiny"), name="rearrangement-tiny-no-seeds",
                          engine=replace(get_task("rearrangement-tiny").engine, plays_seeds=False)))
    return "rearrangement-tiny-no-seeds"
