"""Lanes (evaluation/lanes.py): operating points as envs of one loop give each point's one-point run."""

from __future__ import annotations

from functools import partial

import pytest

from ask4help.evaluation import helpers as H
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import run_helper_who
from ask4help.evaluation.helpers import Ask4HelpHelper
from ask4help.evaluation.lanes import AskPoint, LanePlan, run_lanes
from ask4help.tasks import get_task

from toy_envs import problem

POINTS = [AskPoint(0), AskPoint(10), AskPoint(22, 0.9), AskPoint(10, 0.5), AskPoint(29)]
KEYS = ("success", "expert_proportion", "episode_length", "help_requests", "longest_expert_span")


@pytest.mark.parametrize("engine", ["batched", "reference"])
def test_lanes_equal_one_point_runs(shipped_objectnav, engine):
    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=8)
    prob = problem(setup, agent)
    # 4 envs per point, 8 lanes per loop: two points per loop, the last loop with one
    plan = LanePlan(envs=4, seed=3, engine=engine, lanes_per_loop=8)
    lanes = run_lanes(prob, policy, POINTS, episodes, "val", plan)
    assert len(lanes) == len(POINTS)
    for point, (rows, who) in zip(POINTS, lanes, strict=True):
        helper = Ask4HelpHelper(policy, point.reward_config, ask_threshold=point.ask_threshold)
        one, one_who = run_helper_who(prob, helper, episodes, "val", num_envs=4, seed=3)
        assert [[r[k] for k in KEYS] for r in rows] == [[r[k] for k in KEYS] for r in one], point
        assert who == one_who
    assert len({tuple(r["expert_proportion"] for r in rows) for rows, _ in lanes}) > 1  # the points differ


def test_a_sweeps_ask4help_points_as_lanes_equal_each_points_own_run(shipped_objectnav, monkeypatch):
    """A sweep's job (its points and every repeat of them) is one loop of lanes, and each point's
    row is its own run's, repeat by repeat."""
    from ask4help.config import SweepConfig
    from ask4help.evaluation import lanes as lanes_module
    from ask4help.evaluation.sweep import Point, SweepInputs, lane_jobs, measure, measure_lanes

    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=6)
    inputs = SweepInputs(problem(setup, agent), policy, episodes, "val")
    cfg = SweepConfig(envs=3, repeats=2)
    points = [
        Point(
            "points",
            "ask4help",
            p,
            lambda p=p: Ask4HelpHelper(policy, p.reward_config, ask_threshold=p.ask_threshold),
            reward_config=p.reward_config,
            lane=(policy, p),
        )
        for p in POINTS[:3]
    ]
    baselines = [
        Point("points", "nh", 0.3, partial(H.NaiveHelper, 0.3)),
        Point("points", "mc", 0.2, partial(H.ModelConfusion, 0.2)),
        Point("mn", "mn", "5x10", partial(H.HeuristicMN, 5, 10)),  # a step limit of its own
        Point("points", "none", None, H.NoHelp),
    ]
    assert lane_jobs(points + baselines, cfg) == [points, baselines]  # one loop for each kind
    loops = []
    run_chunk = lanes_module._run_chunk
    monkeypatch.setattr(lanes_module, "_run_chunk", lambda *a: loops.append(len(a[2])) or run_chunk(*a))
    for pt, row in zip(baselines, measure_lanes(inputs, cfg, baselines), strict=True):
        assert row == measure(inputs, cfg, pt), pt.method
    laned = measure_lanes(inputs, cfg, points)
    assert loops == [len(baselines) * cfg.repeats, len(points) * cfg.repeats]  # one loop per job
    for pt, row in zip(points, laned, strict=True):
        assert row == measure(inputs, cfg, pt)


def test_repeats_as_lanes_equal_each_repeats_own_run(shipped_objectnav):
    """``evaluate --repeats``: each repeat (another seed of the episodes' draws) as lanes of one loop
    gives that seed's one-point run, ``over_ask`` included."""
    from ask4help.evaluation.lanes import HelperPoint, run_repeats

    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=8)
    prob = problem(setup, agent, agent_noise="episode")
    plan = LanePlan(envs=4, seed=0, engine="batched")
    seeds = [5, 6, 7]
    cases = [
        (AskPoint(10), lambda: Ask4HelpHelper(policy, 10)),
        (HelperPoint(partial(H.NaiveHelper, 0.3)), partial(H.NaiveHelper, 0.3)),
    ]
    for point, make in cases:
        runs = run_repeats(prob, policy, point, episodes, "val", seeds, plan)
        assert len(runs) == len(seeds)
        for seed, (rows, who) in zip(seeds, runs, strict=True):
            one, one_who = run_helper_who(prob, make(), episodes, "val", num_envs=4, seed=seed)
            assert rows == one and who == one_who, (point, seed)
        assert len({tuple(r["expert_proportion"] for r in rows) for rows, _ in runs}) > 1  # the seeds' draws differ
