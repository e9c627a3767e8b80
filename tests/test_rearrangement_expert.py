"""The rearrangement expert: it solves the val episodes, also from random mid-episode states
(objects dropped in odd places, something in hand), and it never claims Done on an unfinished
room unless it has given an object up. And the CLI on the tiny task."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ask4help.envs.rearrangement.env import DONE
from ask4help.tasks import get_task


def _finish(env, expert, limit=10_000):
    for _ in range(limit):
        a = expert.act(env)
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            return a, info["episode_metrics"]
    raise AssertionError("no episode end")


@pytest.fixture(scope="module")
def task():
    return get_task("rearrangement")


def test_expert_solves_val_episodes(task):
    env, expert = task.env("val"), task.make_expert()
    episodes = task.episodes("val")[::2]  # 150 of 300, every scene and every size (measured: 300 of 300)
    solved = 0
    for ep in episodes:
        env.reset(options={"episode": ep})
        last, m = _finish(env, expert)
        assert last == DONE, ep.episode_id
        gave_up = expert.given_up(env)
        assert m["success"] == 1.0 or gave_up, f"{ep.episode_id}: Done on an unfinished room"
        solved += m["success"] == 1.0
    assert solved / len(episodes) >= 0.98


def test_expert_from_random_mid_episode_states(task):
    env, expert = task.env("val"), task.make_expert()
    rng = np.random.default_rng(5)
    episodes = task.episodes("val")[3::10]
    solved, held = 0, 0
    for ep in episodes:
        env.reset(options={"episode": ep})
        for a in rng.integers(0, 6, size=int(rng.integers(10, 60))):  # random non-Done actions
            env.step(int(a))
        held += env.unwrapped.held >= 0
        _, m = _finish(env, expert)
        assert m["success"] == 1.0 or expert.given_up(env), f"{ep.episode_id}: Done on an unfinished room"
        solved += m["success"] == 1.0
    assert solved / len(episodes) >= 0.95
    assert held > 0  # some of these started with an object in hand


def test_expert_from_a_restored_state_is_the_same(task):
    env, expert = task.env("val"), task.make_expert()
    env.reset(options={"episode": task.episodes("val")[-1]})
    for _ in range(7):
        env.step(expert.act(env))
    state = env.get_state()
    first = [expert.act(env)]
    env.step(first[0])
    env.set_state(state)
    assert expert.act(env) == first[0]


@pytest.mark.slow
def test_cli_evaluate_tiny_expert_and_none(run_cli, tmp_path):
    code, out, err = run_cli(
        "evaluate", "--task", "rearrangement-tiny", "--helper", "expert", "--episodes", "5", "--json"
    )
    assert code == 0, err
    r = json.loads(out)
    assert r["episodes"] == 5 and r["success"] == 1.0 and r["fixed_strict"] == 1.0
    assert r["misplaced"] == 0.0 and r["energy"] == 0.0 and r["expert_proportion"] == 1.0
    # --helper none needs an agent: a few PPO steps of train-agent make one (phase 2 starts here)
    code, out, err = run_cli(
        "train-agent",
        "--task",
        "rearrangement-tiny",
        "--steps",
        "256",
        "--envs",
        "4",
        "--out",
        str(tmp_path / "agent"),
        "--no-progress",
    )
    assert code == 0, err
    code, out, err = run_cli(
        "evaluate",
        "--task",
        "rearrangement-tiny",
        "--helper",
        "none",
        "--episodes",
        "5",
        "--agent",
        str(tmp_path / "agent" / "model.safetensors"),
        "--json",
    )
    assert code == 0, err
    r = json.loads(out)
    assert r["episodes"] == 5 and r["expert_proportion"] == 0.0
    assert {"fixed_strict", "misplaced", "energy"} <= set(r)
