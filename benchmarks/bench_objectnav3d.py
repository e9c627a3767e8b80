"""3D ObjectNav speed on one process (pin it to one core: ``taskset -c 0``): env steps/s with the
RGB frame rendered (Mesa's software EGL) at several frame sizes, house generation + pose graph per
scene, reset, and the expert's query. Prints a markdown table; run directly or with `make bench`."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from table import print_table

from ask4help.config import ObjectNav3DConfig
from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
from ask4help.envs.objectnav3d.episodes import load_episodes
from ask4help.envs.objectnav3d.scenes import load_house, scene_graph
from ask4help.experts.objectnav3d import PoseGraphExpert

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


def main() -> list[tuple[str, str]]:
    base = ObjectNav3DConfig()
    rows = []
    t = time.perf_counter()
    ids = [f"train-{i}" for i in range(5)]
    for s in ids:
        load_house(s, base)
        scene_graph(s, base)
    rows.append(("house generation + pose graph, per scene (once per process)", f"{(time.perf_counter() - t) / len(ids):.2f} s"))
    for w, h in SIZES:
        cfg = replace(base, nav=replace(base.nav, frame_width=w, frame_height=h))
        rows.append((f"env steps/s, {w}x{h} RGB frame" + (" (the task's)" if (w, h) == (80, 60) else ""),
                     f"{steps_per_s(cfg):.0f}"))
    env = ObjectNav3DEnv("val")
    episodes = load_episodes("val")
    env.reset(options={"episode": episodes[0]})
    rows.append(("reset, same house", f"{timed(lambda: env.reset(options={'episode': episodes[0]}), 50) * 1e3:.1f} ms"))
    k = [0]

    def switch():  # val-0 <-> val-1, both generated already: the world is rebuilt each time
        k[0] += 1
        env.reset(options={"episode": episodes[20 * (k[0] % 2)]})

    switch()
    rows.append(("reset, another house (world rebuilt)", f"{timed(switch, 20) * 1e3:.1f} ms"))
    expert = PoseGraphExpert()
    rows.append(("expert query", f"{timed(lambda: expert.act(env), 20_000) * 1e6:.2f} µs"))
    print_table(rows, note="one process")
    return rows


if __name__ == "__main__":
    main()
