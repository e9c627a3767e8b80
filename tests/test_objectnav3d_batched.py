"""The batched 3D ObjectNav engine is exactly ObjectNav3DEnv, step for step: frames (bit for bit),
rewards, terminations, truncations, episode metrics and the expert's actions, over long random
action sequences with autoreset; on every val scene here (every val and test scene:
``benchmarks/bench_objectnav3d.py --check-all``), and for episodes drawn from a split and for reset
seeds (on val: train splits draw the same way, and their houses would cost the suite ~9 s more)."""

from __future__ import annotations

import numpy as np
import pytest

from ask4help.config import ObjectNav3DConfig
from ask4help.envs.objectnav3d.batched import BatchedObjectNav3D, episode_of_seed
from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
from ask4help.envs.objectnav3d.episodes import load_episodes
from ask4help.errors import Ask4HelpError
from ask4help.experts.objectnav3d import PoseGraphExpert

pytestmark = pytest.mark.slow


def _compare(batch, envs, reset, steps: int, rng, follow_envs: int) -> tuple[int, int]:
    """Step ``batch`` and the reference ``envs`` with the same actions; ``reset(i)`` starts env i's
    next episode. Returns (episodes ended, of which truncated)."""
    n = len(envs)
    expert = PoseGraphExpert()
    ref_obs = [reset(i) for i in range(n)]
    obs = batch.reset(seed=0) if batch.split is not None else batch.reset()
    ended = truncated = 0
    for t in range(steps):
        for i in range(n):
            assert np.array_equal(obs["rgb"][i], ref_obs[i]["rgb"]), (t, i)
            assert obs["target"][i] == ref_obs[i]["target"], (t, i)
        expert_actions = batch.expert_actions()
        assert expert_actions.tolist() == [expert.act(e) for e in envs], t
        # the first envs mostly follow the expert (episodes end by End, right or wrong); the others act
        # at random with a rare End, so their episodes also run to the step limit
        follow = np.where(np.arange(n) < follow_envs, 0.7, 0.0)
        actions = np.where(rng.random(n) < follow, expert_actions, rng.choice(4, n, p=[0.5, 0.249, 0.249, 0.002]))
        out = batch.step(actions)
        obs = out.obs
        for i, env in enumerate(envs):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert out.reward[i] == r and out.terminated[i] == term and out.truncated[i] == trunc, (t, i)
            assert out.dist_to_target[i] == info["dist_to_target"], (t, i)
            if term or trunc:
                m = info["episode_metrics"]
                assert (out.success[i], out.spl[i], out.episode_length[i], out.dist_to_target[i]) == (
                    m["success"],
                    m["spl"],
                    m["episode_length"],
                    m["dist_to_target"],
                ), (t, i)
                assert np.array_equal(out.final_obs["rgb"][i], o["rgb"]), (t, i)
                o = reset(i)
                ended += 1
                truncated += bool(trunc)
            ref_obs[i] = o
    return ended, truncated


def test_the_batch_is_exactly_the_reference_env_on_every_val_scene():
    cfg = ObjectNav3DConfig()
    episodes = load_episodes("val")
    num_envs = 15  # env i starts in scene val-i (20 episodes a scene, in order)
    schedule = [episodes[20 * i : 20 * (i + 1)] for i in range(num_envs)]
    assert len({e.scene_id for row in schedule for e in row}) == 15
    batch = BatchedObjectNav3D(schedule, cfg)
    envs = [ObjectNav3DEnv("val", cfg) for _ in range(num_envs)]
    cursor = [0] * num_envs

    def reset(i):
        obs, _ = envs[i].reset(options={"episode": schedule[i][cursor[i] % len(schedule[i])]})
        cursor[i] += 1
        return obs

    ended, truncated = _compare(batch, envs, reset, 200, np.random.default_rng(0), follow_envs=8)
    assert ended > 30 and truncated >= 3, (ended, truncated)
    assert batch.rendered.all()


def test_drawn_episodes_and_reset_seeds_are_the_reference_envs():
    cfg = ObjectNav3DConfig()
    n = 3
    # drawn from val (its houses are built already; train splits draw the same way)
    batch = BatchedObjectNav3D.drawn("val", n, cfg)
    envs = [ObjectNav3DEnv("val", cfg) for _ in range(n)]
    first = [True] * n

    def reset(i):  # as a vector env reset with seed 0: env i seeded once with i, then drawing on
        obs, _ = envs[i].reset(seed=i) if first[i] else envs[i].reset()
        first[i] = False
        return obs

    ended, _ = _compare(batch, envs, reset, 120, np.random.default_rng(1), follow_envs=2)
    assert ended >= 4
    assert not batch.rendered.all()  # only the scenes visited were rendered
    # a reset seed plays the episode the env's reset(seed) draws
    for seed in (0, 7, 123456):
        env = ObjectNav3DEnv("val", cfg)
        env.reset(seed=seed)
        assert episode_of_seed("val", seed, cfg) == env.episode
    seeded = BatchedObjectNav3D([[5, 6], [7]], cfg, split="val")
    seeded.reset()
    assert seeded.pose.tolist()[1] == seeded.ep_pose[2] and seeded.target[0] == episode_of_seed("val", 5).category


def test_state_round_trip_and_observation_ids():
    batch = BatchedObjectNav3D.drawn("val", 4)
    batch.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        batch.step(rng.integers(0, 3, 4))
    state = batch.get_state()
    ids = batch.observation_ids()
    assert np.array_equal(batch.observations_of(ids)["rgb"], batch.observations()["rgb"])
    assert ids.max() < batch.num_observation_ids
    actions = rng.integers(0, 4, (40, 4))
    first = [batch.step(a).reward for a in actions]
    batch.set_state(state)
    assert [batch.step(a).reward.tolist() for a in actions] == [r.tolist() for r in first]


def test_bad_actions_and_schedules_are_refused():
    episodes = load_episodes("val")
    batch = BatchedObjectNav3D([episodes[:1], episodes[1:2]])
    batch.reset()
    with pytest.raises(Ask4HelpError, match="0..3"):
        batch.step(np.array([0, 7]))
    with pytest.raises(Ask4HelpError, match="episode list per env"):
        BatchedObjectNav3D([[], []])
    with pytest.raises(Ask4HelpError, match="reset seeds only with the split"):
        BatchedObjectNav3D([[3]])
    with pytest.raises(Ask4HelpError, match="shape"):
        batch.set_state({**batch.get_state(), "pose": [1, 2, 3]})
