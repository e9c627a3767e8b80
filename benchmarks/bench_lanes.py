"""Lanes against one-point runs: agent steps per second of evaluating many operating points.

The shipped ObjectNav policy at ``--points`` operating points (its 30 configurations with sampled
decisions, then configurations at ask threshold 0.5) on ``--episodes`` calib episodes, 16 envs per
point: once one point at a time (``run_helper``, the baseline, on the batched engine), then as lanes
(``evaluation/lanes.py``) with loops of 256, 1024 and 4096 envs on the batched engine and with the
feature cache. Reports each run's wall time, agent steps/s and its ratio to the baseline measured in
the same run, and how many episodes end differently from the baseline (float rounding of batched
forwards, and the cache's). One torch thread; the machine is named in the output.

Run: ``python benchmarks/bench_lanes.py [--points 32] [--episodes 48]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace

import torch


def main() -> None:
    from ask4help.evaluation.calibration import calibration_episodes
    from ask4help.evaluation.evaluate import run_helper
    from ask4help.evaluation.helpers import Ask4HelpHelper
    from ask4help.evaluation.lanes import AskPoint, LanePlan, run_lanes
    from ask4help.help.loading import load_deployment
    from ask4help.tasks import get_task

    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=32)
    ap.add_argument("--episodes", type=int, default=48)
    args = ap.parse_args()
    torch.set_num_threads(1)
    task = get_task("objectnav")
    problem, policy, _ = load_deployment(task)
    problem = replace(problem, expert=None)
    episodes = calibration_episodes(task, args.episodes, 0, "calib")
    points = [AskPoint(i % 30, None if i < 30 else 0.5) for i in range(args.points)]

    t = time.perf_counter()
    base = [
        run_helper(
            problem,
            Ask4HelpHelper(policy, p.reward_config, ask_threshold=p.ask_threshold),
            episodes,
            "calib",
            num_envs=16,
            seed=0,
            reward_config=p.reward_config,
            engine="batched",
        )
        for p in points
    ]
    base_s = time.perf_counter() - t
    steps = sum(r["episode_length"] for rows in base for r in rows)
    out = {
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch thread",
        "points": args.points,
        "episodes": args.episodes,
        "agent_steps": steps,
        "one_point": {"seconds": round(base_s, 2), "steps_per_s": round(steps / base_s)},
    }
    for engine in ("batched", "cached"):
        for lanes in (256, 1024, 4096):
            t = time.perf_counter()
            runs = run_lanes(problem, policy, points, episodes, "calib", LanePlan(16, 0, engine, lanes))
            s = time.perf_counter() - t
            changed = sum(
                a["success"] != b["success"] for (rows, _), ref in zip(runs, base) for a, b in zip(rows, ref)
            )
            out[f"lanes_{engine}_{lanes}"] = {
                "seconds": round(s, 2),
                "steps_per_s": round(steps / s),
                "speedup": round(base_s / s, 2),
                "episodes_changed": changed,
                "of": len(points) * len(episodes),
            }
            print(engine, lanes, out[f"lanes_{engine}_{lanes}"], flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
