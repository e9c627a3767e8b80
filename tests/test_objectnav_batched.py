"""The batched ObjectNav engine is exactly ObjectNavEnv, step for step, on every val and test scene:
observations, rewards, terminations, truncations, episode metrics and the expert's actions, over
long random action sequences with autoreset."""

from __future__ import annotations

import numpy as np
import pytest

from ask4help.config import ObjectNavConfig
from ask4help.envs.objectnav.batched import BatchedObjectNav
from ask4help.envs.objectnav.env import ObjectNavEnv
from ask4help.envs.objectnav.episodes import load_episodes
from ask4help.errors import Ask4HelpError
from ask4help.experts.shortest_path import ShortestPathExpert


def _schedule(split: str, num_envs: int) -> list[list]:
    episodes = load_episodes(split)
    return [episodes[i::num_envs] for i in range(num_envs)]


@pytest.mark.parametrize("split", ["val", "test"])
def test_the_batch_is_exactly_the_reference_env(split):
    cfg = ObjectNavConfig()
    num_envs, steps = 30, 400  # every scene in the first steps (env i starts at episode i), ~4 episodes each
    schedule = _schedule(split, num_envs)
    assert len({e.scene_id for row in schedule for e in row}) == 15
    batch = BatchedObjectNav(schedule, cfg)
    envs = [ObjectNavEnv(split, cfg) for _ in range(num_envs)]
    expert = ShortestPathExpert()
    rng = np.random.default_rng(0)
    cursor = [0] * num_envs

    def reset(i):
        obs, _ = envs[i].reset(options={"episode": schedule[i][cursor[i] % len(schedule[i])]})
        cursor[i] += 1
        return obs

    ref_obs = [reset(i) for i in range(num_envs)]
    obs = batch.reset()
    ended, truncated = 0, 0
    for t in range(steps):
        for i in range(num_envs):
            assert np.array_equal(obs["image"][i], ref_obs[i]["image"]), (t, i)
            assert obs["direction"][i] == ref_obs[i]["direction"] and obs["target"][i] == ref_obs[i]["target"]
        expert_actions = batch.expert_actions()
        assert expert_actions.tolist() == [expert.act(e) for e in envs]
        # the first 15 envs mostly follow the expert (episodes end by End, right or wrong); the others act
        # at random with a rare End, so their episodes also run to the step limit
        follow = np.where(np.arange(num_envs) < 15, 0.7, 0.0)
        actions = np.where(
            rng.random(num_envs) < follow, expert_actions, rng.choice(4, num_envs, p=[0.4, 0.295, 0.295, 0.01])
        )
        out = batch.step(actions)
        obs = out.obs
        for i, env in enumerate(envs):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert out.reward[i] == r and out.terminated[i] == term and out.truncated[i] == trunc, (t, i)
            if term or trunc:
                m = info["episode_metrics"]
                assert (out.success[i], out.spl[i], out.episode_length[i], out.dist_to_target[i]) == (
                    m["success"],
                    m["spl"],
                    m["episode_length"],
                    m["dist_to_target"],
                ), (t, i)
                o = reset(i)
                ended += 1
                truncated += bool(trunc)
            ref_obs[i] = o
    assert ended > 60 and truncated > 3  # many episodes ended, by End and by the step limit


def test_bad_actions_and_schedules_are_refused():
    batch = BatchedObjectNav(_schedule("val", 2))
    batch.reset()
    with pytest.raises(Ask4HelpError, match="0..3"):
        batch.step(np.array([0, 7]))
    with pytest.raises(Ask4HelpError, match="episode list per env"):
        BatchedObjectNav([[], []])


def _tables_digest(scene: str) -> tuple:
    from ask4help.envs.objectnav.batched import scene_tables

    t = scene_tables(scene, ObjectNavConfig.tiny())
    return t.obs_image.sum(), t.expert_actions(0).tolist()


def _no_tables(*args, **kwargs):
    raise AssertionError("a forked worker computed a scene's tables the driver had warmed")


def test_a_warmed_split_is_computed_once_and_workers_forked_after_it_look_it_up(monkeypatch):
    """``warm_split`` (the engine's ``EngineSpec.warm``, before a sweep's or a calibration's workers
    fork): each scene's pose tables computed once over the workers, kept here equal to a lazy
    computation (the categories' expert actions too), and a worker forked afterwards computes none."""
    from ask4help.envs.objectnav import pose_tables
    from ask4help.envs.objectnav.scenes import split_scene_ids
    from ask4help.evaluation.executor import ForkedExecutor

    from toy_envs import warmed_cache

    cfg = ObjectNavConfig.tiny()
    scenes = split_scene_ids("val", cfg.splits)
    kept = {
        key[0]: t for key, t in warmed_cache(monkeypatch, pose_tables, "_TABLES", "objectnav-tiny", "batched").items()
    }
    assert sorted(kept) == sorted(scenes)
    for s in scenes:
        lazy = pose_tables.compute_pose_tables(kept[s].scene, cfg.view_size)
        assert np.array_equal(kept[s].obs_image, lazy.obs_image) and np.array_equal(kept[s].next_pose, lazy.next_pose)
        assert np.array_equal(kept[s].expert_actions(0), lazy.expert_actions(0)) and kept[s]._expert  # computed there
    monkeypatch.setattr(pose_tables, "compute_pose_tables", _no_tables)
    digests = list(ForkedExecutor(2).map(_tables_digest, scenes))
    assert digests == [(kept[s].obs_image.sum(), kept[s].expert_actions(0).tolist()) for s in scenes]
