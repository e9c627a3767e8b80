"""Evaluation runs on the batched engine and gives exactly what the reference loop gives: the same
per-episode metrics and who-acted records for every kind of helper, under both agent-noise modes
(episode noise included: each episode's draws are read from a tape drawn when it starts), with
step limits and budgets, with a corrupted expert over the task's; another expert and tasks without an
engine stay on the reference."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation import helpers as H
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import evaluation_engine, run_helper, run_helper_who
from ask4help.experts.base import Expert
from ask4help.experts.corrupted import CorruptedExpert
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.noise import episode_identity
from ask4help.help.train import HelpSetup
from ask4help.tasks import get_task

from toy_envs import problem, untrained_agent


def _both(setup, agent, make_helper, episodes, split="val", agent_noise="batch", **kw):
    out = {}
    for engine in ("reference", "batched"):
        rows, who = run_helper_who(
            problem(setup, agent, agent_noise=agent_noise), make_helper(), episodes, split, engine=engine, **kw
        )
        out[engine] = (rows, who)
    return out


def _same_rows(a: list[dict], b: list[dict]) -> bool:
    """Equal rows, NaN equal to NaN (rearrangement has no SPL)."""
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(np.array_equal(x[k], y[k], equal_nan=True) for k in x) for x, y in zip(a, b)
    )


HELPERS = {
    "none": H.NoHelp,
    "nh": lambda: H.NaiveHelper(0.2),
    "mc": lambda: H.ModelConfusion(0.3),
    "mn": lambda: H.HeuristicMN(10, 20),
}


@pytest.mark.parametrize("noise", ["batch", "episode"])
@pytest.mark.parametrize("name", [*HELPERS, "ask4help", "ask4help-budget"])
def test_objectnav_val_rows_and_who_records_equal_the_reference(shipped_objectnav, name, noise):
    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=36)
    if name.startswith("ask4help"):
        make = lambda: H.Ask4HelpHelper(policy, 13)  # noqa: E731
        if name.endswith("budget"):
            setup = replace(setup, loop=replace(setup.loop, budget=5))
    else:
        make = HELPERS[name]
    out = _both(setup, agent, make, episodes, num_envs=7, seed=3, agent_noise=noise)
    (ref, who_r), (fast, who_f) = out["reference"], out["batched"]
    assert len(ref) == len(fast) == 36
    assert ref == fast  # every metric of every episode, bit for bit (over_ask too, under episode noise)
    assert who_r == who_f and [len(w) for w in who_r] == [r["episode_length"] for r in ref]
    if noise == "episode":
        assert all("over_ask" in r for r in fast)
    if name == "mn":
        assert max(r["episode_length"] for r in fast) <= 30


def test_episode_noise_does_not_depend_on_the_batch(shipped_objectnav):
    """Under episode noise the agent alone gives each episode the same draws at any batch size, on
    the batched engine as on the reference loop."""
    agent, _, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=20)
    rows = [
        run_helper(problem(setup, agent, agent_noise="episode"), H.NoHelp(), episodes, "val", num_envs=n, seed=1)
        for n in (1, 6, 20)
    ]
    assert rows[0] == rows[1] == rows[2]
    assert 0 < np.mean([r["success"] for r in rows[0]]) < 1


@pytest.mark.parametrize("split", ["val", "train-ask"])
def test_rearrangement_tiny_rows_equal_the_reference_under_episode_noise(split):
    """On the fixed val list and on reset seeds drawn from train-ask (the engine plays them)."""
    task = get_task("rearrangement-tiny")
    agent = untrained_agent(task.name)
    episodes = select_episodes(task, split, limit=10)
    assert evaluation_engine(get_task(task.name), split=split) == "batched"
    out = _both(
        HelpSetup(task=task.name),
        agent,
        lambda: H.NaiveHelper(0.3),
        episodes,
        split=split,
        num_envs=4,
        seed=2,
        agent_noise="episode",
    )
    (ref, who_r), (fast, who_f) = out["reference"], out["batched"]
    assert _same_rows(ref, fast) and who_r == who_f
    assert set(task.metric_keys) <= set(out["batched"][0][0])


class _Planner(Expert):
    def act(self, env):
        return 0


@pytest.mark.parametrize("noise", ["batch", "episode"])
@pytest.mark.parametrize("name", ["objectnav", "rearrangement-tiny"])
def test_a_corrupted_expert_on_the_batched_engine_gives_the_reference_rows(shipped_objectnav, name, noise):
    """CE-eps over the task's expert: the batched engine draws its corruptions as the per-env
    corrupted experts do (one generator in env order under batch noise, each episode's own under
    episode noise), and asks the engine's expert only where it is not corrupted."""
    task = get_task(name)
    agent, setup = (shipped_objectnav[0], shipped_objectnav[2]) if name == "objectnav" else (
        untrained_agent(name), HelpSetup(task=name))  # fmt: skip
    episodes = select_episodes(task, "val", limit=12)
    out = {}
    for engine in ("reference", "batched"):
        expert = task.corrupted_expert(0.4, seed=5)
        prob = replace(problem(setup, agent, agent_noise=noise), expert=expert)
        out[engine] = run_helper_who(prob, H.NaiveHelper(0.4), episodes, "val", num_envs=4, seed=5, engine=engine)
    (ref, who_r), (fast, who_f) = out["reference"], out["batched"]
    assert _same_rows(ref, fast) and who_r == who_f
    clean = run_helper(
        problem(setup, agent, agent_noise=noise), H.NaiveHelper(0.4), episodes, "val", num_envs=4, seed=5
    )
    assert not _same_rows(clean, fast)  # the corruption changed episodes


def test_engine_choice_and_refusals(engineless_task):
    assert evaluation_engine(get_task("objectnav")) == "batched"
    assert evaluation_engine(get_task("objectnav"), "reference") == "reference"
    corrupted = get_task("objectnav").corrupted_expert(0.2, seed=0)
    assert evaluation_engine(get_task("objectnav"), "auto", corrupted) == "batched"  # CE-eps over its own expert
    other = CorruptedExpert(_Planner(), 0.2)  # CE-eps over another expert
    assert evaluation_engine(get_task("objectnav"), "auto", other) == "reference"
    assert evaluation_engine(get_task(engineless_task)) == "reference"  # no batched engine
    assert evaluation_engine(get_task("objectnav3d"), split="train-ask") == "batched"  # its engine plays reset seeds
    assert evaluation_engine(get_task("rearrangement"), split="train-ask") == "batched"  # so does rearrangement's
    with pytest.raises(Ask4HelpError, match="another expert needs --engine reference"):
        evaluation_engine(get_task("objectnav"), "batched", other)
    with pytest.raises(Ask4HelpError, match=f"task '{engineless_task}' has no batched engine"):
        evaluation_engine(get_task(engineless_task), "batched")
    with pytest.raises(Ask4HelpError, match="--engine.*'fast'.*auto, batched, reference"):
        evaluation_engine(get_task("objectnav"), "fast")


def test_episodes_outlast_the_engines_step_limit(shipped_objectnav):
    """An episode longer than the engine's step limit said goes on with the same draws (and its
    who-record grows)."""
    agent, _, setup = shipped_objectnav
    task = get_task("objectnav")
    episodes = select_episodes(get_task(task), "val", limit=4)
    ref_rows = run_helper(
        problem(setup, agent, agent_noise="episode"),
        H.NoHelp(),
        episodes,
        "val",
        num_envs=4,
        seed=0,
        engine="reference",
    )
    engine = task.batched_engine("val", 4, [[e] for e in episodes])
    engine.max_steps = 7  # the who-records start 7 rows long and must grow
    loop = HelpVectorEnv(
        engine,
        agent,
        setup.rewards,
        setup.loop,
        obs_to_tensor=task.obs_to_tensor,
        fixed_reward_config=0,
        agent_noise="episode",
        split="val",
        episode_ids=tuple(episode_identity(e, i) for i, e in enumerate(episodes)),
    )
    loop.reset(seed=0)
    ended = {}
    while len(ended) < 4:
        _, _, done, _, infos = loop.step(np.zeros(4, dtype=np.int64))
        for i in np.flatnonzero(done):
            ended.setdefault(int(i), float(infos["episode_metrics"]["episode_length"][i]))
    assert [ended[i] for i in range(4)] == [r["episode_length"] for r in ref_rows]


@pytest.mark.slow
@pytest.mark.parametrize("split, limit", [("val", 10), ("train-ask", 5)])
def test_objectnav3d_rows_equal_the_reference_on_fixed_episodes_and_reset_seeds(split, limit):
    """The 3D engine's looked-up frames give the shipped agent and policy exactly the reference
    loop's episodes, on the fixed val list and on reset seeds drawn from train-ask."""
    from ask4help.help.loading import load_agent_or_default, load_policy_or_default

    task = get_task("objectnav3d")
    agent = load_agent_or_default(get_task("objectnav3d"), None)[0]
    policy, setup, _ = load_policy_or_default(get_task("objectnav3d"), None, agent, None)
    episodes = select_episodes(get_task(task), split, limit=limit)
    assert evaluation_engine(get_task("objectnav3d"), split=split) == "batched"
    out = _both(
        setup,
        agent,
        lambda: H.Ask4HelpHelper(policy, 12),
        episodes,
        split=split,
        num_envs=5,
        seed=1,
        agent_noise="episode",
    )
    (ref, who_r), (fast, who_f) = out["reference"], out["batched"]
    assert len(ref) == limit and ref == fast and who_r == who_f
    assert 0 < sum(r["expert_proportion"] for r in fast)  # the policy asked: both loops answered alike


def test_cached_engine_is_the_batched_engine_but_for_rare_rounding(shipped_objectnav):
    """--engine cached looks the agent's encoder features up: the rows are the batched engine's but
    where float rounding flips a sampled action (measured: 36 of 36 val episodes identical here)."""
    agent, policy, setup = shipped_objectnav
    episodes = select_episodes(get_task("objectnav"), "val", limit=36)
    rows = {
        engine: run_helper(
            problem(setup, agent, agent_noise="episode"),
            H.Ask4HelpHelper(policy, 13),
            episodes,
            "val",
            num_envs=6,
            seed=3,
            engine=engine,
        )
        for engine in ("batched", "cached")
    }
    same = sum(a == b for a, b in zip(rows["batched"], rows["cached"]))
    assert same >= 30, same
    assert evaluation_engine(get_task("objectnav"), "cached") == "cached"
    task = get_task("rearrangement-tiny")
    tiny = untrained_agent(task.name)
    with pytest.raises(Ask4HelpError, match="--engine cached: task 'rearrangement-tiny'.*names no observations"):
        run_helper(
            problem(HelpSetup(task=task.name), tiny),
            H.NoHelp(),
            select_episodes(get_task(task), "val", limit=2),
            "val",
            engine="cached",
        )
