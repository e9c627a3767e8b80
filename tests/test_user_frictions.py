"""The frictions a new user met (issue 41, items 5 and 6), each on a user's task written here: a
corridor whose env prints to stdout in reset and step (as third-party envs do), given by
``module:attribute``.

- ``--json`` writes the object alone on stdout (or to ``--json-out FILE``), whatever else prints;
- tables printed to a pipe keep their full headers;
- commands that take a policy use the agent it records, and a policy given with the wrong
  ``--task`` is refused naming the ``module:attribute`` it records;
- ``demo`` runs a user's task with its own policy, or refuses naming a command that works;
- ``sweep --grid reduced`` fits its grid to the policy's calibration and to what the baselines
  cost this agent, and ``--threshold-points`` without thresholded calibration is said.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

USER_MODULE = textwrap.dedent('''
    """A corridor: walk right to the last cell and call Done (0 left, 1 right, 2 done)."""
    import os

    import gymnasium as gym
    import numpy as np
    import torch
    from gymnasium import spaces

    from ask4help import Task
    from ask4help.agents.base import AgentStep, FrozenAgent
    from ask4help.experts.base import Expert

    N = 6
    NOISY = os.environ.get("NOISY_CORRIDOR") == "1"


    class Corridor(gym.Env):
        metadata = {"render_modes": ["rgb_array"]}

        def __init__(self):
            self.render_mode = "rgb_array"  # the replays draw its frames
            self.max_steps = 20
            self.observation_space = spaces.Dict({"pos": spaces.Box(0, 1, (N,), np.float32)})
            self.action_space = spaces.Discrete(3)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            if NOISY:
                print("corridor: reset")  # a third-party env's chatter ...
                os.write(1, b"corridor: C-level reset\\n")  # ... and a C library's, on file descriptor 1
            self.pos, self.t = int(self.np_random.integers(0, N - 2)), 0
            self.start = self.pos
            return self._obs(), {}

        def render(self):
            frame = np.zeros((16, 16 * N, 3), np.uint8)
            frame[:, 16 * self.pos : 16 * (self.pos + 1)] = 255
            return frame

        def _obs(self):
            o = np.zeros(N, np.float32)
            o[self.pos] = 1
            return {"pos": o}

        def step(self, a):
            if NOISY:
                print("corridor: step", int(a))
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
        def __init__(self):
            super().__init__()
            torch.manual_seed(0)
            self.num_actions, self.belief_size = 3, 8
            self.gru = torch.nn.GRUCell(N, 8)
            self.head = torch.nn.Linear(8, 3)

        def initial_state(self, b):
            return torch.zeros(1, b, 8)

        def step(self, obs, state, episode_start):
            h = state[0] * (~episode_start).float().unsqueeze(-1)
            h = self.gru(obs["pos"].float(), h)
            return AgentStep(self.head(h), h.unsqueeze(0), h)


    def make_agent():
        return TinyAgent()


    TASK = Task(name="frictions-corridor", make_env=lambda split, seed: Corridor(), make_expert=GoRight,
                splits=("train-ask", "val"))
''')

T = ("--task", "userfrictions:TASK")
A = ("--agent", "userfrictions:make_agent")
SRC = str(Path(__file__).resolve().parents[1] / "src")


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("frictions")
    (d / "userfrictions.py").write_text(USER_MODULE)
    return d


@pytest.fixture
def in_user_dir(user_dir, monkeypatch):
    monkeypatch.chdir(user_dir)
    monkeypatch.syspath_prepend(str(user_dir))
    yield user_dir
    sys.modules.pop("userfrictions", None)


def _cli(cwd: Path, *args: str, noisy: bool = True) -> subprocess.CompletedProcess:
    """The real console script in a process of its own: stdout is a pipe (not a terminal), and
    the env's prints go through the process's own file descriptor 1."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(cwd), SRC]), "NOISY_CORRIDOR": "1" if noisy else "0"}
    env.pop("COLUMNS", None)
    return subprocess.run(
        [sys.executable, "-m", "ask4help", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def test_json_is_alone_on_stdout_whatever_the_env_prints(user_dir):
    run = _cli(user_dir, "evaluate", *T, *A, "--helper", "nh", "--p", "0.3", "--episodes", "6", "--json")
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)  # the whole of stdout is the one object
    assert result["episodes"] == 6 and result["helper"] == "nh"
    assert "corridor: reset" in run.stderr and "corridor: C-level reset" in run.stderr  # the chatter went there
    assert "corridor: step" in run.stderr
    # --json-out FILE: the same object, written atomically; with --json too, stdout is still the object alone
    out = user_dir / "eval.json"
    run = _cli(user_dir, "evaluate", *T, *A, "--helper", "nh", "--p", "0.3", "--episodes", "6", "--json",
               "--json-out", str(out))  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert json.loads(out.read_text()) == json.loads(run.stdout) == result
    assert not list(user_dir.glob("*.tmp*"))


def test_json_out_without_json_keeps_the_table_and_is_checked_before_the_work(in_user_dir, run_cli):
    out = in_user_dir / "table.json"
    code, stdout, err = run_cli("evaluate", *T, *A, "--helper", "none", "--episodes", "4", "--json-out", str(out))
    assert code == 0, err
    assert json.loads(out.read_text())["episodes"] == 4 and "success" in stdout
    code, _, err = run_cli(
        "evaluate", *T, *A, "--helper", "none", "--episodes", "4", "--json-out", str(in_user_dir / "no" / "x.json")
    )
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--json-out" in lines[0], err


def test_tables_on_a_pipe_keep_their_full_headers(user_dir):
    run = _cli(user_dir, "evaluate", *T, *A, "--helper", "none", "--episodes", "4", noisy=False)
    assert run.returncode == 0, run.stderr
    assert "…" not in run.stdout
    for header in ("success", "expert_proportion", "expert_actions", "episode_length", "help_requests"):
        assert header in run.stdout, (header, run.stdout)


@pytest.fixture(scope="module")
def trained(user_dir):
    """A policy trained on the user's task (its run directory), with a calibration beside it."""
    run = user_dir / "run"
    r = _cli(user_dir, "train", *T, *A, "--out", str(run), "--steps", "1024", "--envs", "4", "--no-progress",
             noisy=False)  # fmt: skip
    assert r.returncode == 0, r.stderr
    policy = run / "model.safetensors"
    r = _cli(user_dir, "calibrate", *T, *A, "--policy", str(policy), "--episodes", "12", noisy=False)
    assert r.returncode == 0, r.stderr
    return policy


@pytest.mark.slow
def test_commands_take_the_agent_the_policy_records(trained, in_user_dir, run_cli):
    policy = ("--policy", str(trained))
    args = ("evaluate", *T, *policy, "--helper", "ask4help", "--reward-config", "29", "--episodes", "6", "--json")
    code, out, err = run_cli(*args)  # no --agent: the one the policy records
    assert code == 0, err
    assert json.loads(out)["agent"] == "userfrictions:make_agent"
    code, _, err = run_cli("calibrate", *T, *policy, "--episodes", "12", "--extend")
    assert code == 0, err
    code, out, err = run_cli("replay", *T, *policy, "--reward-config", "29", "--episodes", "1", "--out", "rp")
    assert code == 0, err
    # without --task: one line naming the module:attribute the policy records, to paste
    code, _, err = run_cli("evaluate", *policy, "--helper", "ask4help", "--reward-config", "1", "--episodes", "2")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--task userfrictions:TASK" in lines[0], err


@pytest.mark.slow
def test_demo_runs_a_users_task_with_its_own_policy(trained, in_user_dir, run_cli):
    # without a policy: one line naming a command that works for this task (checked below)
    code, _, err = run_cli("demo", *T, "--out", "nodemo")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--policy" in lines[0] and "userfrictions:TASK" in lines[0], err
    assert "ask4help train --task userfrictions:TASK" in lines[0] and not (in_user_dir / "nodemo").exists()
    # an uncalibrated policy: the one line names calibrate, which takes the task as given
    bare = in_user_dir / "bare.safetensors"
    bare.write_bytes(trained.read_bytes())
    code, _, err = run_cli("demo", *T, "--policy", str(bare), "--out", "nodemo")
    assert code == 2 and f"ask4help calibrate --task userfrictions:TASK --policy {bare}" in err, err
    code, _, err = run_cli("calibrate", *T, "--policy", str(bare), "--episodes", "4")
    assert code == 0, err
    code, out, err = run_cli(
        "demo", *T, "--policy", str(trained), "--out", "demo", "--episodes", "6", "--repeats", "1", "--workers", "1"
    )
    assert code == 0, err
    where = in_user_dir / "demo" / "frictions-corridor"
    results = json.loads((where / "results.json").read_text())
    assert results["run"]["task"] == "userfrictions:TASK" and results["run"]["agent"] == "userfrictions:make_agent"
    assert {p["method"] for p in results["points"]} >= {"ask4help", "nh", "mc", "none", "expert"}
    replays = json.loads((where / "replays" / "replays.json").read_text())
    assert replays["helper"] == "ask4help" and len(replays["episodes"]) == 3
    assert "reduced grid fitted on 6 train-ask episodes" in err


def _with_silent_configs(policy: Path, silent: range) -> dict:
    """The policy's calibration rewritten so that configurations ``silent`` never ask."""
    from ask4help.evaluation.calibration import calibration_path

    path = calibration_path(policy)
    cal = json.loads(path.read_text())
    for r in cal["configs"]:
        if r["reward_config"] in silent:
            r.update(expert_proportion=0.0, asked_at_all=0.0, expert_actions=0.0)
            r["proportions"] = [0.0] * cal["episodes"]
    path.write_text(json.dumps(cal))
    return cal


@pytest.mark.slow
def test_the_reduced_grid_is_fitted_to_the_policy_and_the_agent(trained, in_user_dir, run_cli):
    from ask4help.config import DEMO_SWEEP
    from ask4help.evaluation.grid_fit import fit_grid
    from ask4help.evaluation.sweep_inputs import SweepFiles, load_sweep_inputs
    from ask4help.tasks import get_task

    policy = in_user_dir / "silent.safetensors"
    policy.write_bytes(trained.read_bytes())
    (in_user_dir / "silent.calibration.json").write_text((trained.parent / "model.calibration.json").read_text())
    cal = _with_silent_configs(policy, range(10))
    task = get_task("userfrictions:TASK")
    inputs, _ = load_sweep_inputs(task, "val", SweepFiles(policy=policy), DEMO_SWEEP, 16)
    fitted = fit_grid(inputs, DEMO_SWEEP)
    cfg = fitted.cfg
    asking = {r["reward_config"] for r in cal["configs"] if r["expert_proportion"] > 0}
    assert cfg.reward_configs and set(cfg.reward_configs) <= asking  # none of the configurations that never ask
    assert fitted.split == "train-ask" and fitted.episodes == 16  # the calibration's split, never val
    # the baselines' parameters cost some help but not all of it, on this agent
    for method, params in (("nh", cfg.nh_p), ("mc", cfg.mc_eps)):
        helps = [fitted.help[method][p] for p in params]
        assert params and all(0.0 < h < 1.0 for h in helps), (method, params, helps)
        assert len(set(helps)) == len(helps)  # spread: no two at the same help
    mn = [fitted.help["mn"][f"{m}x{n}"] for m in cfg.mn for n in cfg.mn]
    assert any(0.0 < h < 1.0 for h in mn), (cfg.mn, mn)
    assert max(cfg.mn) <= 20  # the corridor's episodes are at most 20 steps: longer M or N is wasted
    assert fit_grid(inputs, DEMO_SWEEP, workers=2) == fitted  # the probe's points over two processes
    # the sweep records the fitted grid it ran, and says what it was fitted on
    code, _, err = run_cli(
        "sweep", *T, "--policy", str(policy), "--grid", "reduced", "--episodes", "4", "--repeats", "1", "--out", "sw"
    )
    assert code == 0, err
    assert "reduced grid fitted on 4 train-ask episodes" in err  # a sweep of 4 episodes probes no more
    assert "no thresholded points" in err and err.count("warning:") == 1  # the calibration has no thresholds: said
    run = json.loads((in_user_dir / "sw" / "results.json").read_text())["run"]["sweep"]
    assert tuple(run["reward_configs"]) == cfg.reward_configs  # the calibration's, whatever the probe's size
    assert "Model Confusion eps " + ", ".join(f"{e:g}" for e in run["mc_eps"]) in err
    # asked for thresholded points the calibration does not have: one line before any work
    code, _, err = run_cli(
        "sweep", *T, "--policy", str(policy), "--grid", "reduced", "--threshold-points", "8", "--out", "sw2"
    )
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--threshold-points 8" in lines[0] and "--thresholds" in lines[0], err
    assert not (in_user_dir / "sw2").exists()


def test_spread_by_help_leaves_out_what_never_asks_or_always_does():
    from ask4help.evaluation.grid_fit import spread_by_help

    helps = {0.1: 0.0, 0.2: 0.05, 0.3: 0.2, 0.4: 0.2, 0.5: 0.5, 0.6: 0.8, 0.7: 1.0, 0.8: 1.0}
    assert spread_by_help(helps, 3) == (0.2, 0.5, 0.6)  # the least, the middle, the most help inside (0, 1)
    assert spread_by_help(helps, 10) == (0.2, 0.3, 0.5, 0.6)  # one per help level: 0.4 costs what 0.3 does
    assert spread_by_help({0.1: 1.0, 0.2: 1.0}, 5) == (0.1,)  # all expert alone: the cheapest, once


@pytest.mark.parametrize("name", ["objectnav", "rearrangement", "objectnav3d"])
def test_the_fitted_grid_of_a_shipped_policy(name, monkeypatch):
    """The selection itself, on each shipped policy's calibration, with what each point costs
    made up (the probe's episodes are the sweep's business above): the Ask4Help configurations
    spread over the calibrated frontier, as the demo always took them, and the baselines spread
    over help, none at the expert alone."""
    import ask4help.evaluation.grid_fit as grid_fit
    from ask4help.config import DEMO_SWEEP
    from ask4help.evaluation.calibration import load_calibration, spread_configs
    from ask4help.evaluation.sweep import SweepInputs
    from ask4help.help.problem import HelpProblem
    from ask4help.help.train import HelpSetup
    from ask4help.shipped import shipped_checkpoint
    from ask4help.tasks import get_task

    def made_up(inputs, cfg, point):
        assert inputs.split in ("calib", "train-ask") and cfg.repeats == 1
        if point.method in ("none", "expert"):
            return {"expert_proportion": float(point.method == "expert"), "episode_length": 40.0, "success": 0.5}
        if point.method == "mn":
            m, n = point.param
            return {"expert_proportion": n / (m + n) if m < 40 else 0.0}
        p = point.param
        return {"expert_proportion": min(1.0, 1.1 * p) if point.method == "nh" else (1.0 if p >= 0.5 else 2 * p)}

    monkeypatch.setattr(grid_fit, "measure_job", lambda inputs, cfg, job: [made_up(inputs, cfg, p) for p in job])
    task = get_task(name)
    cal = load_calibration(shipped_checkpoint(f"ask4help_{name}.safetensors"))
    inputs = SweepInputs(HelpProblem(task, HelpSetup(task=name), None), None, [], "val", calibration=cal)
    fitted = grid_fit.fit_grid(inputs, DEMO_SWEEP)
    assert fitted.cfg.reward_configs == spread_configs(cal, 8) and fitted.configs_from == "calibration"
    if name == "objectnav3d":
        assert fitted.cfg.reward_configs == (1, 13, 14, 15, 16, 17, 18, 24)  # the shipped calibration's frontier
    assert len(fitted.cfg.nh_p) == len(fitted.cfg.mc_eps) == 5 and max(fitted.cfg.mc_eps) < 0.5
    # M x N over 10, 20 and 40 (fractions of the episodes' 40 steps): M = 40 never asks, so 10 and 20
    assert fitted.cfg.mn == (10, 20) and fitted.help["mn"]["40x10"] == 0.0
