"""What the engine benchmarks share: the steps/s of gymnasium's ``SyncVectorEnv`` over a task's
per-env envs, each step with one expert query per env (the baseline the batched engines are
measured against in the same run)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np


def sync_rate(make_env, expert, n: int, steps: int, episodes) -> float:
    """``SyncVectorEnv`` of ``n`` envs ``make_env(their episodes)`` (env i plays episodes i::n),
    SAME_STEP autoreset; each step asks ``expert`` in every env and acts its action or, with
    probability 0.5, a random non-End action (0..2)."""
    venv = gym.vector.SyncVectorEnv(
        [lambda i=i: make_env(episodes[i::n]) for i in range(n)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        ex = np.array([expert.act(e) for e in venv.envs])
        venv.step(np.where(rng.random(n) < 0.5, ex, rng.integers(3, size=n)))
    return n * steps / (time.perf_counter() - t)


def batched_rate(engine, steps: int) -> float:
    """Steps/s of a batched engine over ``steps`` batch steps after its reset, with the same mix
    as :func:`sync_rate`: the expert's action or, half of the time, a random non-End action."""
    n = engine.num_envs
    engine.reset()
    rng = np.random.default_rng(0)
    coin, rand = rng.random((64, n)) < 0.5, rng.integers(3, size=(64, n))
    t = time.perf_counter()
    for k in range(steps):
        ex = engine.expert_actions()
        engine.step(np.where(coin[k % 64], ex, rand[k % 64]))
    return n * steps / (time.perf_counter() - t)
