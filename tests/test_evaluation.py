"""Helpers' decisions, the corrupted expert, --max-help selection, the sweep's files and the CLI."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from ask4help.agents.base import freeze
from ask4help.config import AskRewardConfig, HelpLoopConfig, SweepConfig
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import helpers as H
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import evaluate_helper, run_helper
from ask4help.evaluation.report import COLUMNS, write_report, write_results
from ask4help.evaluation.selection import pick_max_help
from ask4help.evaluation.sweep import Ablation, SweepInputs, count_points, describe_inputs, run_sweep
from ask4help.experts.base import Expert
from ask4help.experts.corrupted import CorruptedExpert
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.terms import HELP_METRICS
from ask4help.help.train import HelpSetup, make_help_env
from ask4help.tasks import get_task
from ask4help.tasks.objectnav import build_agent

from toy_envs import problem

TINY = "objectnav-tiny"


def _fake_loop(b, logits=None, steps=None):
    """A helper's inputs for ``b`` envs (the loop itself is never passed to a helper)."""
    return H.HelperInputs(agent_logits=logits, steps=np.array(steps or [0] * b))


def test_naive_helper_asks_at_rate_p():
    nh = H.NaiveHelper(0.3)
    nh.reset(1000, seed=1)
    asks = np.concatenate([nh.decide(_fake_loop(1000), {}, None) for _ in range(20)])
    assert abs(asks.mean() - 0.3) < 0.01
    assert H.NaiveHelper(0.0).decide(_fake_loop(5), {}, None).sum() == 0
    with pytest.raises(ValueError):
        H.NaiveHelper(1.5)


def test_model_confusion_margin_rule():
    probs = torch.tensor([[0.5, 0.45, 0.05, 0.0], [0.9, 0.05, 0.05, 0.0], [0.4, 0.3, 0.2, 0.1]])
    logits = probs.clamp_min(1e-9).log()
    mc = H.ModelConfusion(0.2)
    assert mc.decide(_fake_loop(3, logits), {}, None).tolist() == [1, 0, 1]  # margins .05, .85, .10
    assert H.ModelConfusion(0.08).decide(_fake_loop(3, logits), {}, None).tolist() == [1, 0, 0]


def test_mn_heuristic_schedule_and_episode_cut():
    mn = H.HeuristicMN(2, 3)
    assert mn.step_limit == 5
    assert mn.decide(_fake_loop(5, steps=[0, 1, 2, 4, 5]), {}, None).tolist() == [0, 0, 1, 1, 1]
    agent = freeze(build_agent(get_task(TINY).env("val")))
    episodes = select_episodes(get_task(TINY), "val", limit=20)
    m = evaluate_helper(problem(HelpSetup(task=TINY), agent), H.HeuristicMN(2, 3), episodes, "val")
    assert m["episode_length"] <= 5 and m["longest_expert_span"] <= 3


def test_budget_cut_off_in_evaluation():
    agent = freeze(build_agent(get_task(TINY).env("val")))
    episodes = select_episodes(get_task(TINY), "val", limit=20)
    from dataclasses import replace

    setup = HelpSetup(task=TINY)
    setup = replace(setup, loop=replace(setup.loop, budget=1))
    rows = run_helper(problem(setup, agent), H.ExpertOnly(), episodes, "val")
    # the helper asks at every step, the budget grants the first: one expert step per episode
    assert len(rows) == 20 and all(r["expert_actions"] == 1.0 for r in rows)
    assert all(r["expert_proportion"] == pytest.approx(1 / r["episode_length"]) for r in rows)
    assert any(r["episode_length"] > 1 for r in rows)  # the budget cut the expert off, not the episode


class _AlwaysEndExpert(Expert):
    def act(self, env):
        return 3


def test_corrupted_expert_noise_rate():
    ce = CorruptedExpert(_AlwaysEndExpert(), 0.3, seed=0)
    actions = np.array([ce.act(None) for _ in range(20_000)])
    assert abs((actions != 3).mean() - 0.3) < 0.015  # random actions are never End
    assert set(np.unique(actions[actions != 3])) == {0, 1, 2}
    assert all(CorruptedExpert(_AlwaysEndExpert(), 0.0).act(None) == 3 for _ in range(100))


def test_target_success_takes_the_least_help_whose_lower_bound_clears_the_target():
    from ask4help.evaluation.bounds import success_lower_bound
    from ask4help.evaluation.selection import select_for_success

    n = 400  # successes per configuration; more help, more success (as calibrated)
    rows = [(0, 0.01, 300), (1, 0.04, 368), (2, 0.06, 372), (3, 0.09, 386), (4, 0.15, 395), (5, 0.30, 400)]
    cal = {
        "episodes": n,
        "configs": [
            {
                "reward_config": i,
                "expert_proportion": ep,
                "success": k / n,
                "successes": k,
                "expert_proportion_var": 0.01,
            }
            for i, ep, k in rows
        ],
    }
    # 372 / 400 = 0.93 but its bound is below 0.92; 386 / 400 clears 0.95 (bound 0.951)
    assert success_lower_bound(372, n, 0.9) < 0.92 < success_lower_bound(386, n, 0.9)
    assert success_lower_bound(368, n, 0.9) < 0.90  # 0.92 measured is not enough for 0.90 ...
    assert select_for_success(cal, 0.90) == 2  # ... 0.93 is (bound 0.911)
    assert select_for_success(cal, 0.92) == 3
    assert select_for_success(cal, 0.95) == 3
    assert select_for_success(cal, 0.97) == 4
    assert select_for_success(cal, 0.95, confidence=0.99) == 4  # a higher confidence costs help
    with pytest.raises(Ask4HelpError, match="best lower bound is 0.994"):
        select_for_success(cal, 0.999)
    # --max-help with a bound: the upper bound of the expert proportion must be under the target
    # (the default rule, at the default confidence 0.9); the point estimate takes 3 (0.09 measured)
    assert pick_max_help(cal, 0.1).label == 2 == pick_max_help(cal, 0.1, confidence=0.9).label
    assert pick_max_help(cal, 0.1, rule="estimate").label == 3
    old = {"episodes": n, "configs": [{"reward_config": 0, "expert_proportion": 0.1, "success": 0.5}]}
    with pytest.raises(Ask4HelpError, match="recalibrate"):
        select_for_success(old, 0.9)


def test_max_help_rule_estimate_selects_largest_calibrated_proportion_not_above_target():
    cal = {
        "episodes": 150,
        "configs": [
            {"reward_config": i, "expert_proportion": ep, "success": 0.5}
            for i, ep in enumerate([0.02, 0.05, 0.11, 0.18, 0.25])
        ],
    }
    assert pick_max_help(cal, 0.2, rule="estimate").label == 3
    assert pick_max_help(cal, 0.05, rule="estimate").label == 1
    assert pick_max_help(cal, 1.0, rule="estimate").label == 4
    with pytest.raises(Ask4HelpError, match="least is 0.020"):
        pick_max_help(cal, 0.01, rule="estimate")
    with pytest.raises(Ask4HelpError):
        pick_max_help(cal, 1.5, rule="estimate")


def test_tiny_sweep_writes_every_file(tmp_path, run_cli):
    agent = freeze(build_agent(get_task(TINY).env("val")))
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig(fail_costs=(1.0, 2.0, 3.0)))
    probe = make_help_env(problem(setup, agent), "train-ask", 1)
    policy = Ask4HelpPolicy(probe.single_observation_space, setup.policy).eval()
    episodes = select_episodes(get_task(TINY), "val", limit=8)
    cfg = SweepConfig(
        reward_configs=(0, 2),
        nh_p=(0.2,),
        mc_eps=(0.3,),
        ce_eps=(0.0, 0.5),
        mn=(2,),
        repeats=2,
        ablation_configs=None,
        envs=4,
        max_help_rule="estimate",  # the rows' plumbing; the bound rule: tests/test_max_help_cap.py
    )
    calibration = {
        "episodes": 8,
        "configs": [
            {"reward_config": 0, "expert_proportion": 0.04, "success": 0.4},
            {"reward_config": 1, "expert_proportion": 0.5, "success": 0.5},
            {"reward_config": 2, "expert_proportion": 0.09, "success": 0.6},
        ],
    }
    official = replace(setup, loop=HelpLoopConfig(progress_obs=False, action_obs=False))
    official_policy = Ask4HelpPolicy(
        make_help_env(problem(official, agent), "train-ask", 1).single_observation_space
    ).eval()
    assert describe_inputs(official) == "ask4help, official inputs, fail costs 1..3"
    assert describe_inputs(setup) == "ask4help + elapsed + proposed action, fail costs 1..3"
    assert describe_inputs(HelpSetup(task=TINY)) == "ask4help + elapsed + proposed action"  # the default recipe
    assert describe_inputs(HelpSetup(task=TINY, rewards=AskRewardConfig.paper())) == (
        "ask4help + elapsed + proposed action, fail costs 1..30, unscaled"
    )
    inputs = SweepInputs(
        problem=problem(setup, agent),
        policy=policy,
        episodes=episodes,
        split="val",
        calibration=calibration,
        ablations=[Ablation("ask4help, official inputs", official_policy, official)],
    )
    ticks = []
    inputs.progress = ticks.append
    results = run_sweep(inputs, replace(cfg, max_help_targets=(0.05, 0.1, 0.6)))
    assert len(ticks) == count_points(inputs, replace(cfg, max_help_targets=(0.05, 0.1, 0.6)))
    # 0.6 picks configuration 1, which the sweep did not cover: it is measured for its row
    assert [(r["method"], r["param"]) for r in results["deploy"]] == [
        ("--max-help 0.05", 0),
        ("--max-help 0.1", 2),
        ("--max-help 0.6", 1),
    ]
    assert [r["method"] for r in results["budget"]] == ["ask4help (trained without budget)", "mc"]
    assert [(r["method"], r["param"]) for r in results["ablation"]] == [
        ("ask4help, official inputs", 0),
        ("ask4help, official inputs", 2),
    ]
    # points are independent and seeded: two forked workers give the same results in the same order,
    # with the agent alone run once per repeat over the workers before the stages fork (warm_agent_alone)
    from ask4help.evaluation import evaluate as ev

    ev._ALONE.clear()
    assert run_sweep(inputs, replace(cfg, max_help_targets=(0.05, 0.1, 0.6)), workers=2) == results
    warmed = {key[5] for key in ev._ALONE if key[3] == "val" and key[4] == tuple(episodes)}
    assert warmed == {cfg.seed + r for r in range(cfg.repeats)}
    meta = {"task": TINY, "split": "val", "plot_metrics": ["spl"]}  # as the sweep records it
    write_results(tmp_path, results, meta)
    write_report(tmp_path, results, meta, ["a finding"])
    for name in ("results.json", "results.csv", "success_vs_help.png", "spl_vs_help.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "results.json").read_text())
    methods = {p["method"] for p in data["points"]}
    assert methods == {"ask4help", "nh", "mc", "none", "expert", "oracle"}
    for p in data["points"]:
        assert {"method", "param", *HELP_METRICS, "episodes"} <= p.keys()
        assert all(f"{k}_std" in p for k in HELP_METRICS)
    with open(tmp_path / "results.csv") as f:
        header = next(csv.reader(f))
    assert header == ["table", *COLUMNS]
    report = (tmp_path / "report.md").read_text()
    for title in (
        "Trade-off points",
        "CE-eps",
        "M agent steps",
        "at most 20 steps",
        "Deployment by target",
        "Ablations",
    ):
        assert title in report
    # `ask4help report DIR` re-renders the same tables from results.json alone
    (tmp_path / "report.md").unlink()
    code, _, err = run_cli("report", str(tmp_path))
    assert code == 0, err
    assert (tmp_path / "report.md").read_text().split("## Findings")[0] == report.split("## Findings")[0]
    code, _, err = run_cli("report", str(tmp_path / "missing"))
    assert code == 2 and "results.json" in err and len(err.strip().splitlines()) == 1


def test_evaluate_json_keys_and_flag_errors(run_cli):
    code, out, err = run_cli(
        "evaluate",
        "--task",
        "objectnav",
        "--helper",
        "nh",
        "--p",
        "0.5",
        "--episodes",
        "6",
        "--repeats",
        "2",
        "--json",
    )  # the shipped agent
    assert code == 0, err
    data = json.loads(out)
    keys = {
        "success",
        "spl",
        "expert_proportion",
        "expert_actions",
        "episode_length",
        "asked_at_all",
        "longest_expert_span",
        "help_requests",
        "episodes",
    }
    assert keys <= data.keys() and all(f"{k}_std" in data for k in keys - {"episodes"})


def test_bad_helper_flags_are_one_line_errors(run_cli):
    for args, word in (
        (("--helper", "nh"), "--p"),
        (("--helper", "mc"), "--eps"),
        (("--helper", "mn", "--m", "3"), "--n"),
        (("--expert", "corrupted"), "--expert-eps"),
        (("--expert", "oracle"), "oracle"),
        (("--helper", "none", "--reward-config", "3"), "--reward-config"),
        (("--helper", "nh", "--p", "2"), "--p"),
    ):
        code, _, err = run_cli("evaluate", *args, "--episodes", "2")
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and word in lines[0], (args, err)


@pytest.mark.parametrize(
    "rewards, config",
    [
        (AskRewardConfig.paper(), 4),  # unscaled, r_fail = -5
        (AskRewardConfig(fail_costs=(2.0, 7.5)), 1),
    ],
)  # scaled by 1/7.5
def test_mean_return_matches_the_summed_rewards(rewards, config):
    """The calibration's return of a configuration (mean_episode_return, from aggregated help
    metrics) equals the mean over real help-loop episodes of the rewards the loop emitted
    (ask_rewards at every step), summed per episode and unscaled. Each episode's helper is drawn:
    never ask, always ask, or ask at random, so successes and failures (wrong End and time-out),
    with and without help, are all among the episodes; a step limit of 8 (the M x N heuristic's
    cut) ends the long ones as failures."""
    from ask4help.experts import ShortestPathExpert
    from ask4help.help.loop import HelpVectorEnv
    from ask4help.help.rewards import mean_episode_return

    torch.manual_seed(0)
    agent = freeze(build_agent(get_task(TINY).env("val")))
    n = 4
    loop = HelpVectorEnv(
        PerEnvEngine([get_task(TINY).env("val") for _ in range(n)], ShortestPathExpert()),
        agent,
        rewards,
        HelpLoopConfig(step_limit=8),
        fixed_reward_config=config,
    )
    rng = np.random.default_rng(0)
    p_ask = rng.choice([0.0, 1.0, 0.2], size=n)
    loop.reset(seed=0)
    running, sums, episodes = np.zeros(n), [], []
    while len(episodes) < 80:
        _, r, done, _, info = loop.step((rng.random(n) < p_ask).astype(np.int64))
        running += r
        for i in np.flatnonzero(done):
            m = info["episode_metrics"]
            episodes.append({k: m[k][i] for k in ("success", "asked_at_all", "expert_actions", "episode_length")})
            sums.append(running[i])
            running[i] = 0.0
            p_ask[i] = rng.choice([0.0, 1.0, 0.2])
    loop.close()
    mean = {k: np.mean([e[k] for e in episodes]) for k in episodes[0]}
    scale = rewards.fail_costs[config] if rewards.scale_by_fail_cost else 1.0
    assert mean_episode_return(rewards, config, mean) == pytest.approx(np.mean(sums) * scale, rel=1e-9)
    # every term of the return is exercised
    kinds = {(e["success"], e["asked_at_all"]) for e in episodes}
    assert {(1.0, 1.0), (0.0, 1.0), (0.0, 0.0)} <= kinds, kinds
    assert any(e["success"] == 0.0 and e["episode_length"] == 8 for e in episodes)  # cut: a failure too
    assert any(e["success"] == 0.0 and e["episode_length"] < 8 for e in episodes)  # a wrong End
    assert np.std(sums) > 0


def test_findings_state_help_ratio_and_dominance():
    from ask4help.evaluation.report import dominated, findings

    def pt(method, param, ep, sr):
        return {"method": method, "param": param, "expert_proportion": ep, "success": sr}

    ours = [pt("ask4help", 0, 0.05, 0.6), pt("ask4help", 1, 0.1, 0.92)]
    nh = [pt("nh", 0.02, 0.02, 0.45), pt("nh", 0.2, 0.2, 0.8), pt("nh", 0.4, 0.4, 0.95)]
    assert not dominated(nh[0], ours) and dominated(nh[1], ours) and not dominated(nh[2], ours)
    lines = findings({"points": ours + nh + [pt("none", None, 0.0, 0.4)]})
    assert lines[0] == "The agent alone succeeds in 40.0% of episodes."
    at90 = next(x for x in lines if x.startswith("90% success:"))
    assert at90.startswith(
        "90% success: Ask4Help needs 10.0% expert proportion; the best baseline is Naive Helper "
        "p=0.4 at 40.0% (Ask4Help / best baseline = 0.25x: Ask4Help needs less)"
    ), at90
    assert any("92.0% at 10.0% (configuration 1)" in x for x in lines)
    assert lines[-1].startswith("1 of 3 Naive Helper points") and "Naive Helper p=0.02 (2.0% EP, 45.0%)" in lines[-1]


def test_a_sweep_with_per_episode_agent_noise_measures_over_asking():
    agent = freeze(build_agent(get_task(TINY).env("val")))
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig(fail_costs=(1.0, 2.0)))
    policy = Ask4HelpPolicy(
        make_help_env(problem(setup, agent), "train-ask", 1).single_observation_space, setup.policy
    ).eval()
    inputs = SweepInputs(
        problem=problem(setup, agent),
        policy=policy,
        episodes=select_episodes(get_task(TINY), "val", limit=6),
        split="val",
    )
    cfg = SweepConfig(
        reward_configs=(0,),
        nh_p=(0.5,),
        mc_eps=(0.9,),
        ce_eps=(),
        mn=(),
        repeats=1,
        envs=3,
        oracle=False,
        agent_noise="episode",
    )
    results = run_sweep(inputs, cfg)
    rows = {r["method"]: r for r in results["points"]}
    assert rows["none"]["over_ask"] == 0.0 and rows["expert"]["over_ask"] == rows["none"]["success"]
    assert all(0.0 <= r["over_ask"] <= r["asked_at_all"] for r in results["points"])
    assert "over_ask" not in run_sweep(inputs, replace(cfg, agent_noise="batch"))["points"][0]


def test_the_agent_alone_is_run_once_per_episode_list_and_reused(monkeypatch):
    """Under episode noise every point's over_ask compares with the agent alone on the same
    episodes; it is computed once per (setup, agent, split, episodes, seed) and reused, with the
    same rows as a fresh run (whatever the reward configuration, expert or batch size asked)."""
    import ask4help.evaluation.evaluate as E
    from ask4help.evaluation.helpers import ExpertOnly, NaiveHelper, NoHelp

    agent = freeze(build_agent(get_task(TINY).env("val")))
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig(fail_costs=(1.0, 2.0)))
    episodes = select_episodes(get_task(TINY), "val", limit=5)
    monkeypatch.setattr(E, "_ALONE", {})
    calls = []
    real = E.run_helper

    def counting(p, helper, *args, **kwargs):
        calls.append(type(helper).__name__)
        return real(p, helper, *args, **kwargs)

    monkeypatch.setattr(E, "run_helper", counting)
    first = E.run_helper(problem(setup, agent, agent_noise="episode"), ExpertOnly(), episodes, "val", num_envs=2)
    second = E.run_helper(problem(setup, agent, agent_noise="episode"), NaiveHelper(0.5), episodes, "val", num_envs=3)
    assert calls.count("NoHelp") == 1  # the second point reused the first one's agent alone
    alone = real(problem(setup, agent, agent_noise="episode"), NoHelp(), episodes, "val", num_envs=5)
    assert [r["over_ask"] for r in first] == [float(a["success"] == 1.0) for a in alone]
    assert all(r["over_ask"] == float(r["asked_at_all"] == 1.0 and a["success"] == 1.0) for r, a in zip(second, alone))
    E.run_helper(problem(setup, agent, agent_noise="episode"), ExpertOnly(), episodes, "val", seed=1)
    assert calls.count("NoHelp") == 2  # another seed is another agent randomness
