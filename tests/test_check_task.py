"""``check_task``: one expert episode against the task contract, and the commands that run it first."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ask4help.experts.base import Expert
from ask4help.tasks import Task, TaskContractError, check_task, get_task


class Corridor(gym.Env):
    """Walk right to x = 3; ``get_state`` / ``set_state`` round-trip the position."""

    observation_space = gym.spaces.Box(0, 3, (1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.x = min(self.x + int(action), 3)
        done = self.x >= 3
        return np.array([self.x], dtype=np.float32), float(done), done, False, self.info(done)

    def info(self, done):
        return {"success": done, "shortest_path_length": 3}

    def get_state(self):
        return {"x": self.x}

    def set_state(self, state):
        self.x = state["x"]


class NoSuccess(Corridor):
    def info(self, done):
        return {}


class NumpyState(Corridor):
    def get_state(self):
        return {"x": np.int64(self.x)}


class ForgetfulState(Corridor):
    def set_state(self, state):
        self.x = 0  # restores the wrong position


class OutOfSpace(Corridor):
    observation_space = gym.spaces.Box(0, 1, (1,), dtype=np.float32)


class BoxActions(Corridor):
    action_space = gym.spaces.Box(0, 1, (1,))


class Right(Expert):
    def act(self, env) -> int:
        return 1


class BadAction(Expert):
    def act(self, env) -> int:
        return 7


class Idle(Expert):
    def act(self, env) -> int:
        return 0


def _task(env_cls, expert=Right, name=None) -> Task:
    return Task(name=name or env_cls.__name__.lower(), make_env=lambda split, seed: env_cls(), make_expert=expert)


def test_a_task_that_keeps_the_contract_passes_with_its_metrics():
    metrics = check_task(_task(Corridor))
    assert metrics["success"] == 1.0 and metrics["episode_length"] == 3.0 and metrics["spl"] == 1.0


def test_wrappers_are_seen_through():
    task = Task(
        name="wrapped",
        make_env=lambda split, seed: gym.wrappers.RecordEpisodeStatistics(Corridor()),
        make_expert=Right,
    )
    assert check_task(task)["success"] == 1.0


@pytest.mark.parametrize(
    ("env_cls", "expert", "words"),
    [
        (NoSuccess, Right, ["info['success']"]),
        (NumpyState, Right, ["get_state() is not JSON-able"]),
        (ForgetfulState, Right, ["set_state(env.get_state())"]),
        (OutOfSpace, Right, ["not in the env's observation space"]),
        (BoxActions, Right, ["Discrete"]),
        (Corridor, BadAction, ["expert's action 7"]),
        (Corridor, Idle, ["did not end within 50 steps"]),
    ],
)
def test_a_broken_contract_is_one_line_naming_it(env_cls, expert, words):
    with pytest.raises(TaskContractError) as e:
        check_task(_task(env_cls, expert), max_steps=50)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"task {env_cls.__name__.lower()!r}")
    for w in words:
        assert w in message


@pytest.mark.parametrize("name", ["objectnav-tiny", "rearrangement-tiny", "objectnav3d-tiny"])
def test_the_built_in_tasks_keep_the_contract(name):
    assert check_task(get_task(name))["success"] == 1.0  # their experts are exact


USER_TASK = """
import gymnasium as gym
import numpy as np

from ask4help import Task
from ask4help.experts.base import Expert


class Corridor(gym.Env):
    observation_space = gym.spaces.Box(0, 3, (1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.x += int(action)
        return np.array([self.x], dtype=np.float32), 0.0, self.x >= 3, False, {}  # no info["success"]


class Right(Expert):
    def act(self, env):
        return 1


TASK = Task(name="broken-user-task", make_env=lambda split, seed: Corridor(), make_expert=Right)
"""


@pytest.mark.parametrize("command", [["train"], ["evaluate", "--helper", "expert"], ["train-agent"]])
def test_a_command_checks_a_users_task_before_any_work(run_cli, tmp_path, monkeypatch, command):
    (tmp_path / "brokentask.py").write_text(USER_TASK)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    args = [*command, "--task", "brokentask:TASK"] + ([] if command[0] == "evaluate" else ["--out", str(out)])
    code, _, err = run_cli(*args)
    assert code == 2, err
    assert err.strip().count("\n") == 0 and "info['success']" in err and "broken-user-task" in err
    assert not out.exists()
