"""Sweep speed: the demo's grid on val with the shipped checkpoints, ``--workers 1`` against
``--workers 2`` in the same run (points are independent and seeded, so the results must be
identical). Prints a markdown table; run with `make bench` or directly."""

from __future__ import annotations

import os
import time
from dataclasses import replace

import torch
from table import print_table

from ask4help.cli.common import load_agent_or_default, load_policy_or_default
from ask4help.cli.sweep import spread
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.sweep import DEMO_SWEEP, SweepInputs, count_points, run_sweep

EPISODES = 60


def main() -> list[tuple[str, str]]:
    torch.set_num_threads(1)
    agent, _ = load_agent_or_default("objectnav", None)
    policy, setup, _ = load_policy_or_default("objectnav", None, agent)
    episodes = spread(select_episodes("objectnav", "val"), EPISODES)
    cfg = replace(DEMO_SWEEP, repeats=1)
    inputs = SweepInputs(setup=setup, agent=agent, policy=policy, episodes=episodes, split="val")
    times, results = {}, {}
    for workers in (1, 2):
        t = time.perf_counter()
        results[workers] = run_sweep(inputs, cfg, workers=workers)
        times[workers] = time.perf_counter() - t
    assert results[1] == results[2], "workers changed the results"
    rows = [
        ("points (demo grid, 1 repeat)", str(count_points(inputs, cfg))),
        ("val episodes per point", str(EPISODES)),
        ("--workers 1, s", f"{times[1]:.1f}"),
        ("--workers 2, s", f"{times[2]:.1f}"),
        ("speed-up workers 2 / workers 1", f"{times[1] / times[2]:.2f}x"),
        ("identical results", "yes"),
    ]
    print_table(rows, f"{os.cpu_count()} CPUs, torch {torch.__version__}, 1 torch thread per process")
    return rows


if __name__ == "__main__":
    main()
