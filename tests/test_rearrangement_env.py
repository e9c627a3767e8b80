"""The rearrangement env and task: gymnasium's checker, the versioned episode lists, exact
get_state / set_state, the registered tasks and their bad inputs."""

from __future__ import annotations

import collections
import json

import numpy as np
import pytest

from ask4help.envs.rearrangement.env import RearrangementEnv
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.tasks import get_task

from toy_envs import problem


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    for split in ("train-agent", "val"):
        env = RearrangementEnv(split)
        check_env(env, skip_render_check=True)
        env.close()


def test_observation_is_numpy_current_and_goal_views():
    env = RearrangementEnv("val")
    obs, _ = env.reset(options={"episode": get_task("rearrangement").episodes("val", 1)[0]})
    assert set(obs) == {"image", "goal_image", "direction", "held"}
    assert all(isinstance(v, (np.ndarray, np.integer)) for v in obs.values())
    assert obs["image"].shape == obs["goal_image"].shape == (7, 7, 3) and obs["held"] == 0
    assert env.observation_space.contains(obs)


def test_fixed_lists_change_one_to_five_objects():
    episodes = get_task("rearrangement").episodes("val")
    assert len(episodes) == 300 and len({e.episode_id for e in episodes}) == 300
    assert collections.Counter(e.num_changed for e in episodes) == {k: 60 for k in range(1, 6)}
    assert any(s != g for e in episodes for s, g in zip(e.start_open, e.goal_open))
    assert get_task("rearrangement").fixed_episodes("train-ask") is None  # drawn by seed


def test_calib_rooms_are_new_rooms_and_drawn_by_seed():
    """The calibration split: 20 rooms no other split has; its episodes are drawn by seed like train-ask's."""
    from ask4help.envs.rearrangement.scenes import load_scene, split_scene_ids

    def room(sid):
        return repr(load_scene(sid))

    calib = split_scene_ids("calib")
    assert calib == [f"calib-{i}" for i in range(20)]
    others = {room(sid) for split in ("val", "test", "train-ask") for sid in split_scene_ids(split)}
    mine = {room(sid) for sid in calib}
    assert len(mine) == 20 and mine.isdisjoint(others)
    task = get_task("rearrangement")
    assert task.fixed_episodes("calib") is None and task.episodes("calib", 3, 0) == task.episodes("calib", 3, 0)
    assert task.episodes("calib", 3, 0) != task.episodes("train-ask", 3, 0)


def test_state_round_trips_through_json_exactly():
    env, other = RearrangementEnv("train-agent"), RearrangementEnv("train-agent")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for a in rng.integers(0, 6, size=40):
        env.step(int(a))
    state = json.loads(json.dumps(env.get_state()))
    other.reset(seed=99)
    other.set_state(state)
    for a in [*rng.integers(0, 6, size=30).tolist(), 6]:
        o1, r1, t1, _, i1 = env.step(a)
        o2, r2, t2, _, i2 = other.step(a)
        assert r1 == r2 and t1 == t2 and all(np.array_equal(o1[k], o2[k]) for k in o1)
    assert i1["episode_metrics"] == pytest.approx(i2["episode_metrics"], nan_ok=True)
    assert env.reset()[0]["image"].tolist() == other.reset()[0]["image"].tolist()  # the RNG came along


def test_tasks_are_registered_with_their_metrics():
    for name in ("rearrangement", "rearrangement-tiny"):
        task = get_task(name)
        assert {"fixed_strict", "misplaced", "energy"} <= set(task.metric_keys)
        assert task.has_fixed_episodes("val") and not task.has_fixed_episodes("train-agent")


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(UnknownChoiceError):
        RearrangementEnv("nope")
    from ask4help.envs.rearrangement.scenes import load_scene

    with pytest.raises(UnknownChoiceError):
        load_scene("val-99")
    task = get_task("rearrangement")
    with pytest.raises(UnknownChoiceError):
        task.filter_episodes(task.episodes("val"), "val", scene="train-1")
    with pytest.raises(Ask4HelpError):
        RearrangementEnv("val").reset(options={"episode": {"scene_id": "val-0"}})


def test_an_episode_cut_by_a_helpers_step_limit_still_reports_the_task_metrics():
    """The M x N heuristic ends episodes itself (a failure): the env is asked for its metrics then."""
    import math

    from ask4help.agents.base import freeze
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.evaluate import run_helper
    from ask4help.evaluation.helpers import HeuristicMN
    from ask4help.help.train import HelpSetup
    from ask4help.tasks import get_task

    task = "rearrangement-tiny"
    agent = freeze(get_task(task).new_agent(get_task(task).env("val", 0)))
    rows = run_helper(
        problem(HelpSetup(task=task), agent), HeuristicMN(2, 1), select_episodes(get_task(task), "val", limit=4), "val"
    )
    assert all(r["episode_length"] <= 3 for r in rows)
    cut = [r for r in rows if r["episode_length"] == 3]
    assert cut and all(r["success"] == 0.0 for r in cut)
    assert all(not math.isnan(r[k]) for r in cut for k in ("fixed_strict", "misplaced", "energy"))


def test_steps_with_observations_off_keep_the_view_and_move_the_state():
    """``observations_off()`` (the oracle's takeovers): the same rewards, infos and state as normal
    steps, without new views; after it, steps make views again."""
    episode = get_task("rearrangement").episodes("val")[3]
    env, other = RearrangementEnv("val"), RearrangementEnv("val")
    first, _ = env.reset(seed=0, options={"episode": episode})
    other.reset(seed=0, options={"episode": episode})
    with env.observations_off():
        for action in (1, 0, 0, 2, 0, 3):
            a, b = env.step(action), other.step(action)
            assert all(np.array_equal(a[0][k], first[k]) for k in first) and a[1:] == b[1:]
            assert env.get_state() == other.get_state()
    assert not np.array_equal(b[0]["image"], first["image"])  # the view did change: it was held
    a, b = env.step(0), other.step(0)
    assert all(np.array_equal(a[0][k], b[0][k]) for k in b[0]) and a[1:] == b[1:]
