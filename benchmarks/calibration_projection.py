"""What each shipped calibration would take on more CPUs, on paper, from measured jobs.

For a task's shipped policy, the plan of its shipped calibration (the thresholds, calib episodes and
engine its ``.calibration.json`` records) is laid out as jobs of ``--lanes-per-job`` lanes, the
jobs ``calibrate --executor ray`` would send to a cluster. ``--sample-jobs`` of them, evenly
spaced over the plan, are run one after another in this process (after one other job that loads the
checkpoints and fills the caches, untimed); the oracle's traces of the same episodes are timed in
this process too. On ``N`` CPUs, on paper: laying out the jobs, plus every job at the sampled time
per operating point times its points (the last job may hold fewer), packed onto ``N`` CPUs, plus
the oracle's traces split as ``calibrate`` splits them (chunks of up to 64 traces, at least one per
worker), each chunk at its share of the measured time. Not run on a
cluster: a real one adds Ray's per-job cost (``ray_overhead.py``) and each worker's first load.

Run: ``python benchmarks/calibration_projection.py --task rearrangement`` (``--help`` for the sizes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

from ask4help.config import CalibrationPlan
from ask4help.evaluation.calibration import calibration_layout, calibration_oracle
from ask4help.evaluation.executor import SerialExecutor
from ask4help.evaluation.jobs import calibration_jobs, run_job
from ask4help.evaluation.oracle import trace_chunk_size
from ask4help.help.loading import ModelFiles, load_deployment, resolved_model_files
from ask4help.tasks import get_task
from ask4help.threads import limit_torch_threads
from ray_overhead import packed

CPUS = (8, 32, 128)


def shipped_plan(calibration: dict, lanes_per_job: int) -> CalibrationPlan:
    """The plan of a shipped calibration: its episodes, seed, engine and ask thresholds."""
    thresholds = sorted({r["ask_threshold"] for r in calibration["configs"] if r.get("ask_threshold") is not None})
    return CalibrationPlan(
        episodes=int(calibration["episodes"]),
        seed=int(calibration.get("seed", 0)),
        thresholds=tuple(thresholds),
        engine=calibration["engine"],
        lanes_per_job=lanes_per_job,
    )


def oracle_on(cpus: int, seconds: float, traces: int) -> float:
    """The oracle's traces on ``cpus`` CPUs, chunked as ``calibrate`` chunks them."""
    size = trace_chunk_size(traces, cpus)
    chunks = -(-traces // size)
    return seconds * math.ceil(chunks / cpus) / chunks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="objectnav", help="a built-in task with a shipped calibration")
    ap.add_argument("--lanes-per-job", type=int, default=128)
    ap.add_argument("--sample-jobs", type=int, default=3, help="jobs timed (their time per point stands for all)")
    ap.add_argument("--out", type=Path, default=None, help="write the measurements here as JSON")
    args = ap.parse_args()
    limit_torch_threads()

    task = get_task(args.task)
    files = resolved_model_files(task, ModelFiles())
    calibration = json.loads(Path(files.policy).with_suffix(".calibration.json").read_text())
    plan = shipped_plan(calibration, args.lanes_per_job)
    problem, _, _ = load_deployment(task, files)
    t0 = time.perf_counter()
    layout = calibration_layout(problem, plan)
    jobs = calibration_jobs(args.task, files, layout, plan)
    t_layout = time.perf_counter() - t0
    k = min(args.sample_jobs, len(jobs) - 1)
    sample = [round(i * (len(jobs) - 1) / max(1, k - 1)) for i in range(k)] if k > 1 else [len(jobs) - 1]
    warm = next(i for i in range(len(jobs)) if i not in sample)
    run_job(jobs[warm])  # loads the checkpoints, builds the engine's tables and the GRU kernel
    per_job = []
    for i in sample:
        s = time.perf_counter()
        run_job(jobs[i])
        per_job.append(time.perf_counter() - s)
    per_point = sum(per_job) / sum(len(layout.chunks[i]) for i in sample)
    t0 = time.perf_counter()
    calibration_oracle(problem, plan.episodes, plan.seed, executor=SerialExecutor())
    t_oracle = time.perf_counter() - t0
    every = [per_point * len(chunk) for chunk in layout.chunks]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs ({platform.processor() or platform.platform()})",
        "task": args.task,
        "points": sum(len(c) for c in layout.chunks),
        "episodes": plan.episodes,
        "engine": layout.engine,
        "jobs": len(jobs),
        "lanes_per_job": args.lanes_per_job,
        "sampled_jobs": sample,
        "seconds": {
            "layout": round(t_layout, 2),
            "sampled": [round(t, 2) for t in per_job],
            "per_point": round(per_point, 3),
            "oracle_one_process": round(t_oracle, 2),
            "one_cpu": round(t_layout + sum(every) + t_oracle, 1),
        },
        "projected_seconds": {
            str(n): round(t_layout + packed(every, n) + oracle_on(n, t_oracle, plan.episodes), 1) for n in CPUS
        },
    }
    print(json.dumps(result, indent=1))
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
