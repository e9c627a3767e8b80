"""Sweep speed: the demo's grid on val with the shipped checkpoints, each episode with its own agent
randomness (``--agent-noise episode``, as the committed sweep), on the reference loop against the
batched engine (``--engine``), then ``--workers 2`` on the batched engine, in the same run. Points
are independent and seeded and both loops give the same numbers, so every result must be
identical. The oracle's points (reference envs only, the same on both) are left out, so the rows
compare the loops. Prints a markdown table; run with `make bench` or directly."""

from __future__ import annotations

import os
import time
from dataclasses import replace

import torch

from ask4help.config import DEMO_SWEEP
from ask4help.evaluation.episodes import select_episodes, spread
from ask4help.evaluation.sweep import SweepInputs, count_points, run_sweep
from ask4help.help.loading import load_agent_or_default, load_policy_or_default
from ask4help.help.problem import HelpProblem
from ask4help.tasks import get_task

from table import print_table

EPISODES = 60


def main() -> list[tuple[str, str]]:
    torch.set_num_threads(1)
    agent, _ = load_agent_or_default(get_task("objectnav"), None)
    policy, setup, _ = load_policy_or_default(get_task("objectnav"), None, agent)
    episodes = spread(select_episodes(get_task("objectnav"), "val"), EPISODES)
    base = replace(DEMO_SWEEP, repeats=1, oracle=False, agent_noise="episode")
    inputs = SweepInputs(
        problem=HelpProblem(get_task("objectnav"), setup, agent), policy=policy, episodes=episodes, split="val"
    )
    run_sweep(inputs, replace(base, reward_configs=(0,)), workers=1)  # scene tables built once, outside the timings
    times, results = {}, {}
    for label, engine, workers in (
        ("reference", "reference", 1),
        ("batched", "batched", 1),
        ("batched, 2 workers", "batched", 2),
    ):
        from ask4help.evaluation import evaluate

        evaluate._ALONE.clear()  # every run computes the agent alone for over_ask itself
        t = time.perf_counter()
        results[label] = run_sweep(inputs, replace(base, engine=engine), workers=workers)
        times[label] = time.perf_counter() - t
    first = results["reference"]
    assert all(r == first for r in results.values()), "the engine or the workers changed the results"
    ref = times["reference"]
    rows = [
        ("points (demo grid, 1 repeat, no oracle)", str(count_points(inputs, base))),
        ("val episodes per point", str(EPISODES)),
        *((f"--engine {label}, s", f"{t:.1f} ({ref / t:.2f}x)") for label, t in times.items()),
        ("identical results", "yes"),
    ]
    print_table(
        rows,
        f"{os.cpu_count()} CPUs, torch {torch.__version__}, 1 torch thread per process; "
        "ratios against the reference loop with 1 worker",
    )
    return rows


if __name__ == "__main__":
    main()
