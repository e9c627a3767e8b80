"""The batched rearrangement engine (envs/rearrangement/batched.py) against gymnasium's SyncVectorEnv
of RearrangementEnv, in the same run: env steps/s with random actions (autoreset included), then
with an expert query in every env at every step, and where an expert query's time goes (the pose
search, the reference's and the engine's, and the decision). Prints markdown tables; run it directly
(`python benchmarks/bench_rearrangement_engine.py`, pinned with `taskset -c 0` for one core)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from ask4help.envs.rearrangement.batched import BatchedRearrangement
from ask4help.envs.rearrangement.env import RearrangementEnv
from ask4help.envs.rearrangement.episodes import load_episodes
from ask4help.envs.rearrangement.expert import RearrangementExpert, pose_bfs, pose_bfs_fast

from table import print_table

# random actions: few Dones (episodes run ~100 steps, as a trained agent's do), picks, drops and toggles
P = np.array([0.2, 0.2, 0.33, 0.1, 0.07, 0.09, 0.01])


def sync_rate(n: int, steps: int, episodes, expert: bool) -> float:
    venv = gym.vector.SyncVectorEnv(
        [lambda i=i: RearrangementEnv("val", episodes=episodes[i::n]) for i in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    venv.reset(seed=0)
    ex = RearrangementExpert()
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        actions = rng.choice(7, n, p=P)
        if expert:
            e = np.array([ex.act(env) for env in venv.envs])
            actions = np.where(rng.random(n) < 0.5, e, actions)
        venv.step(actions)
    return n * steps / (time.perf_counter() - t)


def batched_rate(n: int, steps: int, episodes, expert: bool) -> float:
    engine = BatchedRearrangement(
        [episodes[i % len(episodes) :: n] or [episodes[i % len(episodes)]] for i in range(n)]
    )
    engine.reset()
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        actions = rng.choice(7, n, p=P)
        if expert:
            actions = np.where(rng.random(n) < 0.5, engine.expert_actions(), actions)
        engine.step(actions)
    return n * steps / (time.perf_counter() - t)


def expert_split(n: int, steps: int, episodes) -> tuple[float, float, float]:
    """µs per queried env, every env queried at every step: the reference's pose search
    (pose_bfs), the batched engine's (pose_bfs_fast, equal), the per-env decision."""
    engine = BatchedRearrangement([episodes[i::n] for i in range(n)])
    engine.reset()
    rng = np.random.default_rng(0)
    ref = fast = decide = 0.0
    for _ in range(steps):
        walk = engine.cell_kind == 0
        t = time.perf_counter()
        for i in range(n):
            pose_bfs(walk[i], int(engine.x[i]), int(engine.y[i]), int(engine.d[i]))
        t0 = time.perf_counter()
        searches = [pose_bfs_fast(walk[i], int(engine.x[i]), int(engine.y[i]), int(engine.d[i])) for i in range(n)]
        t1 = time.perf_counter()
        e = np.array([engine.expert.decide(engine._views[i], walk[i], *searches[i]) for i in range(n)])
        t2 = time.perf_counter()
        ref, fast, decide = ref + t0 - t, fast + t1 - t0, decide + t2 - t1
        engine.step(np.where(rng.random(n) < 0.5, e, rng.choice(7, n, p=P)))
    return tuple(1e6 * v / (n * steps) for v in (ref, fast, decide))


def main() -> list[tuple[str, str]]:
    episodes = load_episodes("val")
    sync = sync_rate(16, 300, episodes, False)
    sync_ex = sync_rate(16, 200, episodes, True)
    rows = [
        ("SyncVectorEnv x16, env steps/s", f"{sync:,.0f}"),
        ("SyncVectorEnv x16 + expert per step, env steps/s", f"{sync_ex:,.0f}"),
    ]
    for n in (16, 256):
        rate = batched_rate(n, max(50, 8000 // n), episodes, False)
        rate_ex = batched_rate(n, max(20, 3000 // n), episodes, True)
        rows += [
            (f"batched engine x{n}, env steps/s", f"{rate:,.0f}"),
            (f"ratio batched x{n} / SyncVectorEnv x16", f"{rate / sync:.1f}x"),
            (f"batched engine x{n} + expert per step, env steps/s", f"{rate_ex:,.0f}"),
            (f"ratio batched x{n} + expert / SyncVectorEnv x16 + expert", f"{rate_ex / sync_ex:.1f}x"),
        ]
    ref, fast, decide = expert_split(16, 100, episodes)
    rows += [
        ("expert query: reference pose search (pose_bfs), µs", f"{ref:,.0f}"),
        ("expert query: batched engine's pose search (pose_bfs_fast), µs", f"{fast:,.0f}"),
        ("expert query: decision (RearrangementExpert.decide), µs", f"{decide:,.0f}"),
    ]
    print_table(rows, note="1 process, numpy")
    return rows


if __name__ == "__main__":
    main()
