"""`ask4help train` end to end on the batched engine against the reference engine, in the same run,
and where the batched path's time goes.

1. End to end: the real command (`ask4help train --task objectnav`, its defaults, shipped agent),
   as a subprocess, once per engine; wall-clock frames/s with start-up included, and the
   trainer's own frames/s (`perf/fps`, the training loop alone).
2. Breakdown: one trainer per engine at the default settings, timers around the engine step, the
   frozen agent's forward (+ its action draw), the rest of the help loop, the policy's rollout
   forwards and buffer writes, and the PPO update.

Run from the repository root or benchmarks/: `python benchmarks/bench_help_train.py` (FRAMES=N to
change the end-to-end length). Pin it with `taskset -c 1` to measure one core.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

FRAMES = int(os.environ.get("FRAMES", 16 * 64 * 24))  # 24 updates of the default 16 envs x 64 steps


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model}, nproc {os.cpu_count()}, {cores} core(s) available to this process, {platform.python_version()}"


def end_to_end(engine: str, frames: int) -> tuple[float, float]:
    """(frames/s wall-clock with start-up, the trainer's perf/fps) of `ask4help train --engine ENGINE`."""
    exe = Path(sys.executable).with_name("ask4help")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(exe), "train", "--task", "objectnav", "--out", f"{tmp}/run", "--steps", str(frames),
               "--checkpoint-every", "0", "--engine", engine, "--no-progress"]
        t = time.perf_counter()
        out = subprocess.run(cmd, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    return stats["global_step"] / wall, stats["perf/fps"]


class Timer:
    def __init__(self):
        self.total: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.total[name] = self.total.get(name, 0.0) + time.perf_counter() - t

        return timed


def breakdown(engine: str, updates: int = 8) -> dict[str, float]:
    """Seconds per 1,000 frames in each part of a training iteration, default settings."""
    import torch

    from ask4help.cli.common import load_agent_or_default
    from ask4help.config import HELP_PPO
    from ask4help.help.train import HelpSetup, help_policy_trainer

    torch.set_num_threads(1)
    agent, _ = load_agent_or_default("objectnav", None)
    cfg = replace(HELP_PPO, checkpoint_every=0)
    tr = help_policy_trainer(HelpSetup(), agent, cfg, None, engine=engine)
    tr.ppo_update(tr.collect_rollout())  # warm-up (pose tables, allocations)
    timer = Timer()
    loop = tr.envs
    if engine == "batched":
        loop.engine.step = timer.wrap("task engine step (+ expert)", loop.engine.step)
    else:
        for env in loop.envs:
            env.step = timer.wrap("task engine step (+ expert)", env.step)
            env.reset = timer.wrap("task engine step (+ expert)", env.reset)
        loop.expert.act = timer.wrap("task engine step (+ expert)", loop.expert.act)
    loop._read_observations = timer.wrap("frozen agent forward + action draw", loop._read_observations)
    loop.step = timer.wrap("help loop step", loop.step)
    tr.collect_rollout = timer.wrap("rollout", tr.collect_rollout)
    tr.ppo_update = timer.wrap("PPO update", tr.ppo_update)
    for _ in range(updates):
        tr.ppo_update(tr.collect_rollout())
    tr.close()
    k = updates * cfg.num_envs * cfg.num_steps / 1000
    t = {name: v / k for name, v in timer.total.items()}
    engine_s = t["task engine step (+ expert)"]
    agent_s = t["frozen agent forward + action draw"]
    return {
        "task engine step (+ expert)": engine_s,
        "frozen agent forward + action draw": agent_s,
        "help loop bookkeeping (rewards, metrics, infos)": t["help loop step"] - engine_s - agent_s,
        "policy forward + action + buffers (rollout rest)": t["rollout"] - t["help loop step"],
        "PPO update": t["PPO update"],
        "total": t["rollout"] + t["PPO update"],
    }


def main() -> None:
    print(f"machine: {machine()}; 1 torch thread per process")
    print(f"\n`ask4help train --task objectnav` (its defaults), {FRAMES:,} frames each, same run:\n")
    print("| engine | frames/s, wall-clock incl. start-up | frames/s, training loop (perf/fps) |\n|---|---|---|")
    rows = {}
    for engine in ("reference", "batched"):
        rows[engine] = end_to_end(engine, FRAMES)
        print(f"| {engine} | {rows[engine][0]:,.0f} | {rows[engine][1]:,.0f} |", flush=True)
    print(f"| ratio batched / reference | {rows['batched'][0] / rows['reference'][0]:.2f}x | "
          f"{rows['batched'][1] / rows['reference'][1]:.2f}x |")
    print("\nWhere the time goes (ms per 1,000 frames, default settings, after a warm-up):\n")
    parts = {e: breakdown(e) for e in ("reference", "batched")}
    print("| part | reference | batched | share of batched |\n|---|---|---|---|")
    for name in parts["batched"]:
        ref, fast = parts["reference"][name], parts["batched"][name]
        share = fast / parts["batched"]["total"]
        print(f"| {name} | {1000 * ref:,.1f} | {1000 * fast:,.1f} | {100 * share:.0f}% |")


if __name__ == "__main__":
    main()
