"""Every report compares Ask4Help with every baseline it measured (issue 41, item 3), on a user's
task written here: a line the agent walks to its end but never finishes (it never calls DONE), so
"M agent steps, then N expert steps" is the cheapest way to success, cheaper than Ask4Help."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from ask4help.agents.base import AgentStep, FrozenAgent, freeze
from ask4help.config import AskRewardConfig, SweepConfig
from ask4help.evaluation.compare import baseline_rows, compare
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.plots import plot
from ask4help.evaluation.report import findings, write_report, write_results
from ask4help.evaluation.sweep import SweepInputs, run_sweep
from ask4help.experts.base import Expert
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.problem import HelpProblem
from ask4help.help.train import HelpSetup, make_help_env
from ask4help.tasks import Task, register_task

GOAL, LIMIT = 5, 16
RIGHT, STAY, DONE = 0, 1, 2


class Line(gym.Env):
    """Cells 0..GOAL; RIGHT moves on, DONE ends (a success at GOAL), LIMIT steps at most."""

    def __init__(self):
        self.observation_space = spaces.Dict({"pos": spaces.Box(0, GOAL, (1,), np.float32)})
        self.action_space = spaces.Discrete(3)
        self.max_steps = LIMIT
        self.pos = self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.t = 0
        return {"pos": np.array([self.pos], np.float32)}, {}

    def step(self, action):
        self.t += 1
        obs = {"pos": np.array([self.pos], np.float32)}
        if action == DONE:
            return obs, 0.0, True, False, {"success": self.pos == GOAL, "shortest_path_length": GOAL + 1}
        if action == RIGHT:
            self.pos = min(self.pos + 1, GOAL)
        return obs, 0.0, False, self.t >= LIMIT, {"success": False} if self.t >= LIMIT else {}


class Finisher(Expert):
    def act(self, env):
        return DONE if env.unwrapped.pos == GOAL else RIGHT


class WalksOn(FrozenAgent):
    """Always RIGHT (by a wide logit margin): reaches the goal, never calls DONE."""

    num_actions, belief_size = 3, 4

    def __init__(self):
        super().__init__()
        self.bias = torch.nn.Parameter(torch.tensor([30.0, 0.0, 0.0]))

    def initial_state(self, batch_size):
        return torch.zeros(1, batch_size, 4)

    def step(self, obs, state, episode_start):
        b = obs["pos"].shape[0]
        return AgentStep(self.bias.expand(b, 3), state, torch.zeros(b, 4))


TASK = register_task(Task(name="line-report-baselines", make_env=lambda split, seed: Line(), make_expert=Finisher))


def row(method, param, ep, sr):
    return {
        "method": method,
        "param": param,
        "expert_proportion": ep,
        "success": sr,
        "episodes": 10,
        "expert_proportion_std": 0.0,
        "success_std": 0.0,
    }


def test_the_findings_name_a_baseline_that_beats_ask4help_at_high_success():
    results = {  # M x N reaches 99% at 7.3%; Ask4Help only at 20.7% (the shape issue 41 reports)
        "points": [
            row("ask4help", 3, 0.02, 0.6),
            row("ask4help", 9, 0.05, 0.86),
            row("ask4help", 14, 0.207, 0.995),
            row("nh", 0.2, 0.2, 0.7),
            row("nh", 0.6, 0.6, 0.99),
            row("mc", 0.5, 0.4, 0.8),
            row("none", None, 0.0, 0.4),
            row("expert", None, 1.0, 1.0),
        ],
        "mn": [row("mn", "10x10", 0.5, 0.9), row("mn", "40x40", 0.073, 1.0)],
        "budget": [row("ask4help (trained without budget)", 9, 0.04, 0.7), row("mc", 0.5, 0.05, 0.62)],
    }
    lines = findings(results)
    at = {level: next(x for x in lines if x.startswith(f"{level} success:")) for level in ("60%", "90%", "99%")}
    assert "the best baseline is M x N 40x40 at 7.3%" in at["99%"] and "M x N beats Ask4Help here" in at["99%"]
    assert "Ask4Help / best baseline = 2.84x" in at["99%"]  # 20.7 / 7.3
    assert "M x N beats Ask4Help here" in at["90%"]  # Ask4Help needs 20.7%, M x N 7.3%
    # at 60% Ask4Help (2%) wins against the best baseline there, the budget row (5%)
    assert "the best baseline is Model Confusion (budget) eps=0.5 at 5.0%" in at["60%"]
    assert "Ask4Help needs less" in at["60%"] and "beats" not in at["60%"]
    summary = next(x for x in lines if x.startswith("A baseline beats Ask4Help"))
    assert "at 3 of 6 success levels" in summary and "90% (M x N 40x40)" in summary, summary
    dominance = next(x for x in lines if "M x N points" in x)
    assert dominance.startswith("1 of 2 M x N points") and "M x N 40x40 (7.3% EP, 100.0%)" in dominance
    assert not any("Ask4Help (trained" in x for x in lines)  # Ask4Help under the budget is no baseline


def test_without_a_better_baseline_the_findings_say_ask4help_needs_less():
    results = {
        "points": [row("ask4help", 1, 0.05, 0.95), row("nh", 0.5, 0.5, 0.95)],
        "mn": [row("mn", "1x1", 0.5, 0.5)],
    }
    lines = findings(results)
    assert not any(x.startswith("A baseline beats") for x in lines)
    at90 = next(x for x in lines if x.startswith("90% success:"))
    assert "Naive Helper p=0.5 at 50.0%" in at90 and "0.10x: Ask4Help needs less" in at90
    assert "M x N never" in at90  # every family is listed, also those that never reach it


@pytest.fixture(scope="module")
def measured():
    """A reduced sweep of the user's task (untrained Ask4Help policy, 6 episodes)."""
    agent = freeze(WalksOn())
    setup = HelpSetup(task=TASK.name, rewards=AskRewardConfig(fail_costs=(1.0, 2.0)))
    torch.manual_seed(0)
    problem = HelpProblem(TASK, setup, agent)
    policy = Ask4HelpPolicy(make_help_env(problem, "train-ask", 1).single_observation_space, setup.policy).eval()
    inputs = SweepInputs(problem=problem, policy=policy, split="val", episodes=select_episodes(TASK, "val", limit=6))
    cfg = SweepConfig(
        reward_configs=(0, 1),
        nh_p=(0.1, 0.5),
        mc_eps=(0.5,),
        ce_eps=(),
        mn=(1, 5),
        repeats=1,
        envs=3,
        oracle=False,
        budget=3,
    )
    return run_sweep(inputs, cfg)


def test_a_sweep_of_a_users_task_reports_every_measured_baseline(measured, tmp_path):
    mn = {r["param"]: r for r in measured["mn"]}
    # five agent steps reach the goal, one expert step calls DONE: every episode succeeds at 1/6 help
    assert mn["5x1"]["success"] == 1.0 and mn["5x1"]["expert_proportion"] == pytest.approx(1 / 6)
    assert any(r["method"] == "mc" for r in measured["budget"])
    meta = {"task": TASK.name, "split": "val"}
    write_results(tmp_path, measured, meta)
    write_report(tmp_path, measured, meta, findings(measured))
    report = (tmp_path / "report.md").read_text()
    table = report.split("## Help needed for a success level")[1].split("## Trade-off")[0]
    for column in (
        "Naive Helper EP",
        "Model Confusion EP",
        "M x N EP",
        "Model Confusion (budget) EP",
        "best baseline",
        "Ask4Help / best baseline",
    ):
        assert column in table, column
    # the findings' best baseline at 99% is the least help among every baseline row, computed here again
    ours = [p for p in measured["points"] if p["method"] == "ask4help"]
    base = (
        [r for r in measured["points"] if r["method"] in ("nh", "mc", "none", "expert")]
        + measured["mn"]
        + [r for r in measured["budget"] if r["method"] == "mc"]
    )
    best = min((r for r in base if r["success"] >= 0.99), key=lambda r: r["expert_proportion"])
    assert best["expert_proportion"] == pytest.approx(1 / 6) and best["param"] == "5x1"
    at99 = next(x for x in report.splitlines() if x.startswith("- 99% success:"))
    assert "M x N 5x1 at 16.7%" in at99
    a = compare(ours, baseline_rows(measured), 0.99)
    if a.ours is None or a.ours["expert_proportion"] > best["expert_proportion"]:
        assert "M x N beats Ask4Help here" in at99
    else:
        assert "beats" not in at99


def test_the_plot_draws_every_baseline_family(measured, tmp_path):
    curve = measured["points"]
    labels = plot(tmp_path, curve, "success", "s.png", None, baseline_rows(measured))
    assert (tmp_path / "s.png").stat().st_size > 0
    assert "Ask4Help" in labels and "Naive Helper" in labels and "Model Confusion" in labels
    assert any(x.startswith("M x N") for x in labels), labels
    assert "Model Confusion (budget)" in labels, labels
    # without the other tables the plot has only the points table's baselines
    assert not any(x.startswith("M x N") for x in plot(tmp_path, curve, "success", "t.png"))


def test_ask4help_report_rerenders_the_comparison(measured, tmp_path, run_cli):
    meta = {"task": TASK.name, "split": "val", "plot_metrics": list(TASK.report.plot_metrics)}  # as a sweep records
    write_results(tmp_path / "cli", measured, meta)
    code, _, err = run_cli("report", str(tmp_path / "cli"))
    assert code == 0, err
    report = (tmp_path / "cli" / "report.md").read_text()
    assert "M x N EP" in report and "the best baseline is" in report
    write_report(tmp_path / "direct", measured, meta, findings(measured))  # what the sweep itself writes
    assert report == (tmp_path / "direct" / "report.md").read_text()
