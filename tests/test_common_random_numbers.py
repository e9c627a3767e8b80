"""Common random numbers (help/noise.py): an episode's result is its own, whatever runs beside it.

Every draw of an evaluation episode (the agent's actions, a sampled Ask4Help decision, Naive
Helper's coin, the corrupted expert's noise) is keyed by the episode, so per-episode results do
not depend on ``--envs`` or the engine, and the agent alone is the oracle with no rescues."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ask4help.evaluation import helpers as H
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.metrics import aggregate
from ask4help.evaluation.oracle import oracle_points
from ask4help.help.noise import bernoulli, episode_identity, episode_key, sample_actions, uniforms
from ask4help.tasks import get_task

from toy_envs import problem

KEYS = ("success", "expert_proportion", "episode_length", "help_requests")


def _rows(rows):
    return [[r[k] for k in KEYS] for r in rows]


def test_draws_are_functions_of_their_coordinates_only():
    keys = np.array([episode_key(0, "val", f"id:{i}") for i in range(6)], dtype=np.uint64)
    steps = np.array([0, 3, 3, 9, 100, 7])
    u = uniforms(keys, steps, 1, 5)
    assert u.shape == (6, 5) and ((u > 0) & (u < 1)).all()
    # the same draws one row at a time, in another order, beside other rows
    for b in (5, 0, 3):
        assert (uniforms(keys[b : b + 1], steps[b : b + 1], 1, 5)[0] == u[b]).all()
    assert not (uniforms(keys, steps, 2, 5) == u).any()  # another stream
    assert not (uniforms(keys, steps + 1, 1, 5) == u).any()  # another step
    assert episode_key(0, "val", "id:a") != episode_key(1, "val", "id:a") != episode_key(0, "test", "id:a")
    # samples follow their distribution (a loose check that cannot flake: 20k draws)
    many = np.arange(20_000, dtype=np.uint64) * np.uint64(7919)
    probs = np.tile([0.2, 0.5, 0.3], (len(many), 1))
    freq = np.bincount(sample_actions(probs, many, np.zeros(len(many))), minlength=3) / len(many)
    assert np.abs(freq - probs[0]).max() < 0.02
    assert abs(bernoulli(0.25, many, np.ones(len(many)), 3).mean() - 0.25) < 0.02


def test_identity_is_the_episode_id_the_value_or_the_place():
    class Ep:
        episode_id = "scene/7"

    assert episode_identity(Ep(), 3) == "id:scene/7"
    assert episode_identity(1234, 3) == "v:1234"
    assert episode_identity(object(), 3) == "#3"  # a repr that is an address is no identity


@pytest.mark.parametrize(
    "make",
    [
        lambda policy: H.NaiveHelper(0.3),
        lambda policy: H.Ask4HelpHelper(policy, 10),  # sampled decisions
        lambda policy: H.Ask4HelpHelper(policy, 22, ask_threshold=0.9),
        lambda policy: H.ModelConfusion(0.3),
    ],
    ids=["nh", "ask4help-sampled", "ask4help-threshold", "mc"],
)
def test_results_do_not_depend_on_the_batch_or_the_engine(shipped_objectnav, make):
    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=12)
    prob = problem(setup, agent)
    one = run_helper(prob, make(policy), episodes, "val", num_envs=1, seed=4, engine="batched")
    five = run_helper(prob, make(policy), episodes, "val", num_envs=5, seed=4, engine="batched")
    ref = run_helper(prob, make(policy), episodes, "val", num_envs=3, seed=4, engine="reference")
    assert _rows(one) == _rows(five) == _rows(ref)
    other_seed = run_helper(prob, make(policy), episodes, "val", num_envs=5, seed=5)
    assert _rows(other_seed) != _rows(five)  # a repeat is another draw


def test_a_corrupted_experts_noise_is_the_episodes_own(shipped_objectnav):
    agent, _, setup = shipped_objectnav
    task = get_task("objectnav")
    episodes = select_episodes(task, "val", limit=8)
    rows = {}
    for envs in (1, 4):
        prob = problem(setup, agent, expert=task.corrupted_expert(0.5, seed=envs))  # its own seed is overridden
        rows[envs] = _rows(run_helper(prob, H.NaiveHelper(0.5), episodes, "val", num_envs=envs, seed=2))
    assert rows[1] == rows[4]


def test_the_agent_alone_is_the_oracle_with_no_rescues(shipped_objectnav):
    agent, _, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=10)
    prob = problem(setup, agent)
    alone = aggregate(run_helper(prob, H.NoHelp(), episodes, "val", num_envs=4, seed=1))
    curve = oracle_points(replace(prob, expert=None), episodes, "val", seed=1)
    none_rescued = next(r for r in curve if r["param"] == 0.0)
    assert none_rescued["success"] == alone["success"]
    assert none_rescued["expert_proportion"] == 0.0


@pytest.mark.parametrize("folder", ["results", "results_rearrangement", "results_objectnav3d"])
def test_in_every_committed_table_the_agent_alone_is_the_oracle_with_no_rescues(folder):
    """The committed sweeps were measured under common random numbers: their agent-alone row and the
    oracle's first point (no episode rescued) are the same episodes with the same draws."""
    import json
    from pathlib import Path

    results = json.loads((Path(__file__).parents[1] / "docs" / folder / "results.json").read_text())
    assert results["run"]["sweep"]["agent_noise"] == "episode"
    alone = next(p for p in results["points"] if p["method"] == "none")
    oracle = next(p for p in results["points"] if p["method"] == "oracle" and p["param"] == 0.0)
    for key in ("success", "episode_length", "spl"):
        assert oracle[key] == alone[key] or (np.isnan(oracle[key]) and np.isnan(alone[key])), key
