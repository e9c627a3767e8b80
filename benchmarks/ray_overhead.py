"""Ray's overhead against the local executor on the same calibration jobs, and what the shipped
calibrations would take on more CPUs.

The jobs are those of ``ask4help calibrate`` for the shipped ObjectNav policy (``--episodes`` calib
episodes, 30 reward configurations x the default ask thresholds; ``--lanes-per-job`` lanes per
job), measured three ways in one run on this machine:

* ``serial``: every job in this process, one after another (each job's time is measured here);
* ``local``: the local executor with ``--workers`` forked processes (``calibrate --workers``);
* ``ray``: a Ray instance started here with ``--workers`` CPUs, each job a Ray task
  (``calibrate --executor ray``); Ray's start-up is timed apart, as a cluster is started once.
  The jobs run twice: on fresh workers (each loads ask4help and the checkpoints with its first job:
  what one ``calibrate`` pays, where the local executor's forks inherit them) and again on the
  same, warm workers (Ray's own cost per job).

All three must give the same rows. Ray's overhead is its wall time over the local executor's for
the same jobs. The projection for N CPUs is on paper: the serial part (laying the jobs out and
merging the rows; the oracle's traces, which stay on the driver, are given apart) plus the jobs
packed longest first onto N CPUs, each at its measured serial time.

Run: ``python benchmarks/ray_overhead.py`` (``--help`` for the sizes).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import platform
import time
from pathlib import Path

from ask4help.config import CalibrationPlan
from ask4help.evaluation.calibration import calibration_layout, merge_calibration
from ask4help.evaluation.executor import ForkedExecutor, SerialExecutor
from ask4help.evaluation.jobs import calibration_jobs, run_job, run_jobs
from ask4help.evaluation.operating_points import DEFAULT_THRESHOLDS
from ask4help.help.loading import ModelFiles, load_deployment, resolved_model_files
from ask4help.tasks import get_task
from ask4help.threads import limit_torch_threads


def _pid() -> int:
    return os.getpid()


def packed(times: list[float], cpus: int) -> float:
    """The wall time of jobs of these durations on ``cpus`` CPUs, longest first to the least loaded."""
    loads = [0.0] * cpus
    for t in sorted(times, reverse=True):
        heapq.heapreplace(loads, loads[0] + t)
    return max(loads)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="calib episodes (the shipped calibration: 400)")
    ap.add_argument("--lanes-per-job", type=int, default=1024)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write the measurements here as JSON")
    args = ap.parse_args()
    limit_torch_threads()

    task = get_task("objectnav")
    files = resolved_model_files(task, ModelFiles())
    problem, net, _ = load_deployment(task, files)
    plan = CalibrationPlan(
        episodes=args.episodes, thresholds=DEFAULT_THRESHOLDS, engine="cached", lanes_per_job=args.lanes_per_job
    )
    t0 = time.perf_counter()
    layout = calibration_layout(problem, plan)
    jobs = calibration_jobs("objectnav", files, layout, plan)
    t_layout = time.perf_counter() - t0

    per_job: list[float] = []

    def timed(job):
        s = time.perf_counter()
        rows = run_job(job)
        per_job.append(time.perf_counter() - s)
        return rows

    run_job(jobs[0])  # load and cache the checkpoints (and build the GRU kernel) outside the timings
    t0 = time.perf_counter()
    serial = run_jobs(timed, jobs, SerialExecutor())
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    merged = merge_calibration(layout, serial)
    t_merge = time.perf_counter() - t0

    t0 = time.perf_counter()
    local = run_jobs(run_job, jobs, ForkedExecutor(args.workers))
    t_local = time.perf_counter() - t0

    import ray

    from ask4help.evaluation.ray_executor import RayExecutor

    src = str(Path(__file__).resolve().parents[1] / "src")
    os.environ["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=args.workers, include_dashboard=False, logging_level="ERROR")
    executor = RayExecutor()
    started = ray.remote(_pid).options(num_cpus=1)
    ray.get([started.remote() for _ in range(args.workers)])  # the worker processes, started (not loaded)
    t_ray_start = time.perf_counter() - t0
    t0 = time.perf_counter()
    on_ray = run_jobs(run_job, jobs, executor)
    t_ray = time.perf_counter() - t0
    t0 = time.perf_counter()
    again = run_jobs(run_job, jobs, executor)  # the same jobs on workers that loaded the checkpoints
    t_ray_warm = time.perf_counter() - t0
    ray.shutdown()
    assert serial == local == on_ray == again, "the executors' rows differ"

    rows = len(merged["configs"])
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs ({platform.processor() or platform.platform()})",
        "points": rows,
        "episodes": args.episodes,
        "jobs": len(jobs),
        "lanes_per_job": args.lanes_per_job,
        "workers": args.workers,
        "seconds": {
            "layout": round(t_layout, 2),
            "merge": round(t_merge, 3),
            "serial": round(t_serial, 2),
            "local": round(t_local, 2),
            "ray": round(t_ray, 2),
            "ray_warm": round(t_ray_warm, 2),
            "ray_start": round(t_ray_start, 2),
            "job_mean": round(sum(per_job) / len(per_job), 2),
            "job_max": round(max(per_job), 2),
        },
        "ray_over_local": round(t_ray / t_local, 3),
        "ray_warm_over_local": round(t_ray_warm / t_local, 3),
        "projected_seconds": {
            str(n): round(t_layout + t_merge + packed(per_job, n), 1) for n in (args.workers, 8, 32, 128)
        },
    }
    print(json.dumps(result, indent=1))
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
