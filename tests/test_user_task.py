"""A user's own task, defined in a file outside the package, through every command by
``module:attribute``: their gymnasium env (behind a plain gym.Wrapper, no get_state, no fixed
episodes), their expert and their own FrozenAgent, without touching the package."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from ask4help.checkpoint import read_checkpoint_meta

USER_MODULE = textwrap.dedent('''
    """A corridor: walk right to the last cell and call Done (0 left, 1 right, 2 done)."""
    import gymnasium as gym
    import numpy as np
    import torch
    from gymnasium import spaces

    from ask4help import Task
    from ask4help.agents.base import AgentStep, FrozenAgent
    from ask4help.experts.base import Expert

    N = 6


    class Corridor(gym.Env):
        def __init__(self):
            self.max_steps = 20
            self.observation_space = spaces.Dict({"pos": spaces.Box(0, 1, (N,), np.float32)})
            self.action_space = spaces.Discrete(3)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.pos, self.t = int(self.np_random.integers(0, N - 2)), 0
            self.start = self.pos
            return self._obs(), {}

        def _obs(self):
            o = np.zeros(N, np.float32)
            o[self.pos] = 1
            return {"pos": o}

        def step(self, a):
            self.t += 1
            if a == 2:
                return self._obs(), 0.0, True, False, {"success": self.pos == N - 1,
                                                       "shortest_path_length": N - self.start}
            self.pos = min(max(self.pos + (1 if a == 1 else -1), 0), N - 1)
            if self.t >= self.max_steps:
                return self._obs(), 0.0, False, True, {"success": False}
            return self._obs(), 0.0, False, False, {}


    class GoRight(Expert):
        def act(self, env):
            return 2 if env.unwrapped.pos == N - 1 else 1


    class TinyAgent(FrozenAgent):
        def __init__(self, actions=3):
            super().__init__()
            torch.manual_seed(0)
            self.num_actions, self.belief_size = actions, 8
            self.gru = torch.nn.GRUCell(N, 8)
            self.head = torch.nn.Linear(8, actions)

        def initial_state(self, b):
            return torch.zeros(1, b, 8)

        def step(self, obs, state, episode_start):
            h = state[0] * (~episode_start).float().unsqueeze(-1)
            h = self.gru(obs["pos"].float(), h)
            return AgentStep(self.head(h), h.unsqueeze(0), h)


    def make_agent():
        return TinyAgent()


    def make_bad_agent():
        return TinyAgent(actions=5)


    TASK = Task(name="corridor", make_env=lambda split, seed: gym.wrappers.RecordEpisodeStatistics(Corridor()),
                make_expert=GoRight, splits=("train-ask", "val"))
    NOT_A_TASK = 3
''')


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("user")
    (d / "mycorridor.py").write_text(USER_MODULE)
    return d


@pytest.fixture
def in_user_dir(user_dir, monkeypatch):
    monkeypatch.chdir(user_dir)
    yield user_dir
    sys.modules.pop("mycorridor", None)


T = ("--task", "mycorridor:TASK", "--agent", "mycorridor:make_agent")


def _json(run_cli, *args):
    code, out, err = run_cli(*args)
    assert code == 0, err
    return json.loads(out)


def test_evaluate_the_baselines_on_a_users_task(in_user_dir, run_cli):
    alone = _json(run_cli, "evaluate", *T, "--helper", "none", "--episodes", "30", "--json")
    expert = _json(run_cli, "evaluate", *T, "--helper", "expert", "--episodes", "30", "--json")
    assert alone["episodes"] == expert["episodes"] == 30 and alone["task"] == "corridor"
    assert expert["success"] == 1.0 and expert["spl"] == 1.0 and expert["expert_proportion"] == 1.0
    assert alone["success"] < 0.5 and alone["expert_proportion"] == 0.0
    assert alone["agent"] == "mycorridor:make_agent"
    nh = _json(run_cli, "evaluate", *T, "--helper", "nh", "--p", "0.5", "--episodes", "30", "--json")
    assert 0.3 < nh["expert_proportion"] < 0.7
    # the same seed gives the same drawn episodes whatever the number of envs
    a = _json(run_cli, "evaluate", *T, "--helper", "expert", "--episodes", "12", "--envs", "3", "--json")
    b = _json(run_cli, "evaluate", *T, "--helper", "expert", "--episodes", "12", "--envs", "5", "--json")
    assert a["episode_length"] == b["episode_length"] and a["episodes"] == b["episodes"] == 12
    for helper in (("mc", "--eps", "0.3"), ("mn", "--m", "3", "--n", "5")):
        assert _json(run_cli, "evaluate", *T, "--helper", *helper, "--episodes", "10", "--json")["episodes"] == 10
    ce = _json(run_cli, "evaluate", *T, "--expert", "corrupted", "--expert-eps", "0.5", "--episodes", "20", "--json")
    assert ce["success"] <= expert["success"]


@pytest.mark.slow
def test_train_calibrate_evaluate_sweep_and_report_a_users_task(in_user_dir, run_cli):
    run = in_user_dir / "run"
    code, out, err = run_cli(
        "train", *T, "--out", str(run), "--steps", "2048", "--envs", "4", "--checkpoint-every", "1024", "--no-progress"
    )
    assert code == 0, err
    meta = read_checkpoint_meta(run / "model.safetensors")
    assert meta["task"] == "corridor" and meta["extra"]["task_ref"] == "mycorridor:TASK"
    from ask4help.rl.run_dir import read_run
    from ask4help.runs import HelpRun

    help_run, _ = read_run(run)  # the run as a value: what --resume continues
    assert isinstance(help_run, HelpRun) and help_run.task == "mycorridor:TASK" and help_run.ppo.total_steps == 2048
    assert help_run.agent == "mycorridor:make_agent" and help_run.agent_checksum == meta["extra"]["agent_checksum"]
    assert meta["extra"]["agent"] == "mycorridor:make_agent" and len(meta["extra"]["agent_checksum"]) == 64
    policy = ("--policy", str(run / "model.safetensors"))
    r = _json(
        run_cli, "evaluate", *T, *policy, "--helper", "ask4help", "--reward-config", "29", "--episodes", "20", "--json"
    )
    alone = _json(run_cli, "evaluate", *T, "--helper", "none", "--episodes", "20", "--json")
    # at the costliest failure the policy asks, and the expert's steps rescue episodes the agent fails
    # alone (measured: success 0.75 at expert proportion 0.61, the agent alone 0.0)
    assert r["episodes"] == 20 and r["expert_proportion"] > 0.0 and r["success"] > alone["success"], (r, alone)
    code, out, err = run_cli("calibrate", *T, *policy, "--episodes", "10")
    assert code == 0, err
    cal = json.loads((run / "model.calibration.json").read_text())
    assert len(cal["configs"]) == 30 and cal["episodes"] == 10
    assert cal["split"] == "train-ask"  # the task defines no calib split: the default falls back
    code, _, err = run_cli("calibrate", *T, *policy, "--episodes", "10", "--split", "calib")
    assert code == 2 and "calib" in err and "train-ask" in err and len(err.strip().splitlines()) == 1, err
    assert json.loads((run / "model.calibration.json").read_text()) == cal  # refused: the file is untouched
    r = _json(
        run_cli, "evaluate", *T, *policy, "--helper", "ask4help", "--max-help", "1.0", "--episodes", "10", "--json"
    )
    assert r["episodes"] == 10
    out_dir = in_user_dir / "sweep"
    code, out, err = run_cli(
        "sweep", *T, *policy, "--grid", "reduced", "--episodes", "6", "--repeats", "1", "--out", str(out_dir)
    )
    assert code == 0, err
    results = json.loads((out_dir / "results.json").read_text())
    assert results["task"] == "corridor" and {p["method"] for p in results["points"]} >= {"ask4help", "nh", "mc"}
    from ask4help.formats import run_from_dict
    from ask4help.runs import SweepRun

    sweep_run = run_from_dict(results["run"], "results.json")  # the sweep as a value, read back
    assert isinstance(sweep_run, SweepRun) and sweep_run.task == "mycorridor:TASK" and sweep_run.episodes == 6
    assert sweep_run.sweep.repeats == 1 and sweep_run.agent == "mycorridor:make_agent"
    code, _, err = run_cli("report", str(out_dir))
    assert code == 0, err
    # the success predictor on the user's agent, and a policy that reads it
    sp = in_user_dir / "sp.safetensors"
    code, out, err = run_cli(
        "train-success-predictor",
        *T,
        "--out",
        str(sp),
        "--episodes",
        "30",
        "--epochs",
        "2",
        "--val-episodes",
        "10",
        "--json",
    )
    assert code == 0, err
    assert json.loads(out)["val"]["episodes"] == 10 and read_checkpoint_meta(sp)["task"] == "corridor"
    code, _, err = run_cli(
        "train",
        *T,
        "--success-predictor",
        str(sp),
        "--out",
        str(in_user_dir / "run_sp"),
        "--steps",
        "512",
        "--envs",
        "4",
        "--no-progress",
    )
    assert code == 0, err
    r = _json(
        run_cli,
        "evaluate",
        *T,
        "--helper",
        "ask4help",
        "--policy",
        str(in_user_dir / "run_sp" / "model.safetensors"),
        "--success-predictor",
        str(sp),
        "--reward-config",
        "3",
        "--episodes",
        "8",
        "--json",
    )
    assert r["episodes"] == 8
    # resume without get_state(): the model exists again, and the warning says it was not exact
    (run / "model.safetensors").unlink()
    for d in (run / "checkpoints").iterdir():
        if d.name.endswith("2048"):
            import shutil

            shutil.rmtree(d)
    code, _, err = run_cli("train", "--resume", str(run), "--no-progress")
    assert code == 0, err
    assert "warning: resume: the envs have no get_state()" in err and "not an exact continuation" in err
    assert read_checkpoint_meta(run / "model.safetensors")["steps"] == 2048


def test_a_task_without_a_built_in_agent_cannot_train_one(in_user_dir, run_cli):
    code, _, err = run_cli(
        "train-agent",
        "--task",
        "mycorridor:TASK",
        "--out",
        str(in_user_dir / "agent_run"),
        "--steps",
        "256",
        "--no-progress",
    )
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "no built-in agent" in lines[0] and "module:attribute" in lines[0], err


@pytest.mark.parametrize(
    "args,words",
    [
        (("--task", "mycorridor:NOPE"), ["mycorridor:NOPE", "no attribute"]),
        (("--task", "mycorridor:NOT_A_TASK"), ["not an ask4help.Task"]),
        (("--task", "nosuchmodule:TASK"), ["cannot import module 'nosuchmodule'"]),
        (("--task", "mycorridor:TASK", "--agent", "mycorridor:make_bad_agent"), ["5 actions", "3"]),
        (("--task", "mycorridor:TASK", "--agent", "mycorridor:NOT_A_TASK"), ["not an ask4help FrozenAgent"]),
        (("--task", "mycorridor:TASK"), ["no shipped agent", "module:attribute"]),
        (("--task", "mycorridor:TASK", "--agent", "mycorridor:make_agent", "--split", "test"), ["test", "val"]),
        (
            ("--task", "mycorridor:TASK", "--agent", "mycorridor:make_agent", "--scene", "val-1"),
            ["no fixed val episodes"],
        ),
    ],
)
def test_a_users_task_errors_are_one_line(in_user_dir, run_cli, args, words):
    code, _, err = run_cli("evaluate", *args, "--helper", "none", "--episodes", "4")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error:"), err
    for w in words:
        assert w in lines[0], (w, lines[0])
