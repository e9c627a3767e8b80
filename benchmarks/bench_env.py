"""Task speed: env steps/s (one env, and the vectorised setting we train with), reset cost,
expert query cost. Prints a markdown table; run with `make bench` or directly."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from ask4help.envs.objectnav.episodes import tables_for
from ask4help.envs.objectnav.scenes import split_scene_ids
from ask4help.experts import ShortestPathExpert
from ask4help.tasks import get_task

from table import print_table


def timed(fn, n):
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> list[tuple[str, str]]:
    cfg = get_task("objectnav").config
    t = time.perf_counter()
    for s in split_scene_ids("train-agent"):
        tables_for(s, cfg)
    warm = (time.perf_counter() - t) / len(split_scene_ids("train-agent"))

    env = get_task("objectnav").env("train-agent")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(3, size=200_000)
    k = [0]

    def step():
        _, _, term, trunc, _ = env.step(int(actions[k[0] % len(actions)]))
        k[0] += 1
        if term or trunc:
            env.reset()

    one = 1 / timed(step, 100_000)
    reset = timed(lambda: env.reset(), 5_000)
    expert = ShortestPathExpert()
    query = timed(lambda: expert.act(env), 100_000)

    n = 16
    venv = gym.vector.SyncVectorEnv(
        [lambda: get_task("objectnav").env("train-agent") for _ in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    venv.reset(seed=0)
    batch = rng.integers(3, size=(5000, n))
    j = [0]

    def vstep():
        venv.step(batch[j[0] % len(batch)])
        j[0] += 1

    vec = n / timed(vstep, 5000)
    rows = [
        ("pose tables, per scene (once per process)", f"{1000 * warm:.0f} ms"),
        ("one env, steps/s (random actions, resets included)", f"{one:,.0f}"),
        (f"SyncVectorEnv x{n}, env steps/s", f"{vec:,.0f}"),
        ("reset", f"{1e6 * reset:.1f} µs"),
        ("expert query", f"{1e6 * query:.2f} µs"),
        ("ratio: expert query / env step", f"{query * one:.3f}"),
    ]
    print_table(rows)
    return rows


if __name__ == "__main__":
    main()
