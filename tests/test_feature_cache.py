"""The frozen agent's encoder features, looked up per observation id on the batched engine
(ask4help.agents.feature_cache): the engine's ids name its observations, the cached features are
the encoder's (up to float rounding), they do not depend on the order the observations were
visited in, and the help loop with the cache gives the loop without it, beliefs aside."""

from __future__ import annotations

import numpy as np
import torch

from ask4help.agents.feature_cache import EncoderFeatureCache
from ask4help.envs.objectnav.batched import BatchedObjectNav
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.terms import _default_obs_to_tensor
from ask4help.tasks import get_task

from toy_envs import untrained_agent


def _setup(num_envs=8):
    task = get_task("objectnav-tiny")
    agent = untrained_agent(task.name)
    return task, agent, BatchedObjectNav.drawn("train-ask", num_envs, task.config)


def test_observation_ids_name_the_engines_observations():
    _, _, engine = _setup()
    engine.reset(seed=3)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        ids = engine.observation_ids()
        assert ((0 <= ids) & (ids < engine.num_observation_ids)).all()
        got, want = engine.observations_of(ids), engine.observations()
        assert set(got) == set(want) and all(np.array_equal(got[k], want[k]) for k in want)
        seen.update(ids.tolist())
        engine.step(rng.integers(0, engine.num_actions, engine.num_envs))
    assert len(seen) > 100  # many distinct observations were compared


def test_cached_features_are_the_encoders_and_independent_of_visiting_order():
    _, agent, engine = _setup()
    calls = []

    def encode(obs):
        calls.append(len(obs["target"]))
        return agent.encode(obs)

    def cache():
        return EncoderFeatureCache(
            encode, engine.observations_of, _default_obs_to_tensor, engine.num_observation_ids, block=64
        )

    engine.reset(seed=0)
    rng = np.random.default_rng(1)
    visits = []
    for _ in range(100):
        visits.append(engine.observation_ids())
        engine.step(rng.integers(0, engine.num_actions, engine.num_envs))
    a, b = cache(), cache()
    for ids in visits:
        fa = a.features(ids)
        with torch.no_grad():
            direct = agent.encode(_default_obs_to_tensor(engine.observations_of(ids)))
        torch.testing.assert_close(fa, direct, rtol=1e-4, atol=1e-4)
    for ids in reversed(visits):  # the other order: the same blocks, the same bits
        b.features(ids[::-1])
    assert a.blocks_encoded == b.blocks_encoded == int(np.unique(np.concatenate(visits) // 64).size)
    every = np.unique(np.concatenate(visits))
    assert torch.equal(a.features(every), b.features(every))
    assert all(n == 64 or n == engine.num_observation_ids % 64 for n in calls)  # whole blocks only
    before = len(calls)
    a.features(every)
    assert len(calls) == before  # nothing new: no encoder call


def test_the_help_loop_with_the_cache_is_the_loop_without_it_beliefs_aside():
    task, agent, _ = _setup()
    loops = [
        HelpVectorEnv(BatchedObjectNav.drawn("train-ask", 8, task.config), agent, feature_cache=c)
        for c in (False, True)
    ]
    assert loops[0].feature_cache is None and loops[1].feature_cache is not None
    obs = [lp.reset(seed=5)[0] for lp in loops]
    rng = np.random.default_rng(2)
    ended = 0
    for t in range(300):
        for k in obs[0]:
            if k == "beliefs":
                np.testing.assert_allclose(obs[0][k], obs[1][k], rtol=1e-4, atol=1e-4, err_msg=str(t))
            else:
                assert np.array_equal(obs[0][k], obs[1][k]), (t, k)
        ask = rng.integers(0, 2, 8)
        outs = [lp.step(ask) for lp in loops]
        assert np.array_equal(outs[0][1], outs[1][1]) and np.array_equal(outs[0][2], outs[1][2]), t
        ended += int(outs[0][2].sum())
        obs = [o[0] for o in outs]
    assert ended > 20


def test_no_cache_where_the_engine_does_not_name_its_observations():
    task = get_task("rearrangement-tiny")
    agent = untrained_agent(task.name)
    loop = HelpVectorEnv(task.batched_engine("train-ask", 2), agent, feature_cache=True)
    assert loop.feature_cache is None  # its objects move: an observation is not a pose and a target
