"""3D ObjectNav speed on one process (pin it to one core: ``taskset -c 0``): env steps/s with the
RGB frame rendered (Mesa's software EGL) at several frame sizes, house generation + pose graph per
scene, reset, the expert's query, and the batched engine (``envs/objectnav3d/batched.py``: a
scene's frames rendered once, then looked up) against ``SyncVectorEnv`` of the env in the same run.
Prints a markdown table; run directly or with `make bench`.

``--check-all``: instead, check the batched engine against ``ObjectNav3DEnv`` step for step on every
val and test scene (``tests/test_objectnav3d_batched.py``'s comparison; the test covers val)."""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import rates
from ask4help.config import ObjectNav3DConfig
from ask4help.envs.objectnav3d.batched import BatchedObjectNav3D
from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
from ask4help.envs.objectnav3d.episodes import load_episodes
from ask4help.envs.objectnav3d.scenes import load_house, scene_graph
from ask4help.experts.objectnav3d import PoseGraphExpert

from table import print_table

SIZES = ((64, 48), (80, 60), (128, 96), (160, 120), (224, 168))


def timed(fn, n):
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def steps_per_s(cfg: ObjectNav3DConfig, n: int = 1500) -> float:
    env = ObjectNav3DEnv("val", config=cfg)
    episode = load_episodes("val")[0]
    env.reset(options={"episode": episode})
    actions = np.random.default_rng(0).integers(3, size=n)  # never End: one episode, one house
    k = [0]

    def step():
        env.step(int(actions[k[0]]))
        k[0] += 1
        if env.step_count >= env.max_steps - 1:
            env.reset(options={"episode": episode})

    rate = 1 / timed(step, n)
    env.close()
    return rate


def sync_rate(n: int, steps: int, episodes) -> float:
    """SyncVectorEnv x n of ObjectNav3DEnv with one expert query per env step."""
    return rates.sync_rate(lambda eps: ObjectNav3DEnv("val", episodes=eps), PoseGraphExpert(), n, steps, episodes)


def batched_rate(n: int, steps: int, episodes) -> tuple[float, float]:
    """(steps/s, seconds to fill its frames) of the batched engine x n, one expert query per env
    step; the frames are filled before the timed steps (rendered by the first engine of the
    process, copied by later ones: ``scene_frames``)."""
    engine = BatchedObjectNav3D([episodes[i % len(episodes) :: n] or [episodes[i % len(episodes)]] for i in range(n)])
    t = time.perf_counter()
    engine.render_scenes(np.arange(len(engine.scene_ids)))
    render = time.perf_counter() - t
    return rates.batched_rate(engine, steps), render


def check_all() -> None:
    """The engine against the reference env on every val and test scene (15 envs, one per scene)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_objectnav3d_batched import _compare

    cfg = ObjectNav3DConfig()
    for split in ("val", "test"):
        episodes = load_episodes(split)
        schedule = [episodes[20 * i : 20 * (i + 1)] for i in range(15)]
        envs = [ObjectNav3DEnv(split, cfg) for _ in range(15)]
        cursor = [0] * 15

        def reset(i, envs=envs, schedule=schedule, cursor=cursor):
            obs, _ = envs[i].reset(options={"episode": schedule[i][cursor[i] % 20]})
            cursor[i] += 1
            return obs

        t = time.perf_counter()
        ended, truncated = _compare(BatchedObjectNav3D(schedule, cfg), envs, reset, 600, np.random.default_rng(0), 8)
        print(
            f"{split}: 15 scenes x 600 steps equal to the reference env ({ended} episodes ended, {truncated} by the "
            f"step limit; {time.perf_counter() - t:.0f} s)"
        )


def main() -> list[tuple[str, str]]:
    base = ObjectNav3DConfig()
    rows = []
    t = time.perf_counter()
    ids = [f"train-{i}" for i in range(5)]
    for s in ids:
        load_house(s, base)
        scene_graph(s, base)
    rows.append(
        (
            "house generation + pose graph, per scene (once per process)",
            f"{(time.perf_counter() - t) / len(ids):.2f} s",
        )
    )
    for w, h in SIZES:
        cfg = replace(base, nav=replace(base.nav, frame_width=w, frame_height=h))
        rows.append(
            (
                f"env steps/s, {w}x{h} RGB frame" + (" (the task's)" if (w, h) == (80, 60) else ""),
                f"{steps_per_s(cfg):.0f}",
            )
        )
    env = ObjectNav3DEnv("val")
    episodes = load_episodes("val")
    env.reset(options={"episode": episodes[0]})
    rows.append(
        ("reset, same house", f"{timed(lambda: env.reset(options={'episode': episodes[0]}), 50) * 1e3:.1f} ms")
    )
    k = [0]

    def switch():  # val-0 <-> val-1, both generated already: the world is rebuilt each time
        k[0] += 1
        env.reset(options={"episode": episodes[20 * (k[0] % 2)]})

    switch()
    rows.append(("reset, another house (world rebuilt)", f"{timed(switch, 20) * 1e3:.1f} ms"))
    expert = PoseGraphExpert()
    rows.append(("expert query", f"{timed(lambda: expert.act(env), 20_000) * 1e6:.2f} µs"))
    renders = []
    for n in (16, 256):
        sync = sync_rate(n, max(2, 1600 // n), episodes)
        fast, render = batched_rate(n, max(50, 40_000 // n), episodes)
        renders.append(render)
        rows.append(
            (
                f"batched engine x{n}, steps/s with expert queries (scenes rendered; SyncVectorEnv x{n}: {sync:.0f})",
                f"{fast:,.0f} ({fast / sync:.0f}x)",
            )
        )
    scenes = len(set(e.scene_id for e in episodes))
    rows.append(
        ("batched engine: rendering a scene's free poses (the process's first engine)", f"{renders[0] / scenes:.2f} s")
    )
    rows.append(("batched engine: copying a scene's frames (a later engine)", f"{renders[1] / scenes * 1e3:.1f} ms"))
    print_table(rows, note="one process")
    return rows


if __name__ == "__main__":
    check_all() if "--check-all" in sys.argv[1:] else main()
