"""``ask4help calibrate``: measure an Ask4Help policy's operating points on calibration episodes."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_option,
    check_executor,
    engine_option,
    episodes_option,
    executor_option,
    jobs_resume_option,
    oracle_option,
    policy_option,
    progress_option,
    ray_address_option,
    resolve_task,
    seed_option,
    split_option,
    success_predictor_option,
    task_option,
    thresholds_option,
    workers_option,
)
from ask4help.cli.output import table_console
from ask4help.config import CalibrationPlan
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.calibration import CALIBRATION_EPISODES, calibration_path
from ask4help.evaluation.operating_points import DEFAULT_THRESHOLDS
from ask4help.help.loading import ModelFiles, load_deployment, resolved_model_files
from ask4help.outputs import check_output_file, write_text_atomic
from ask4help.shipped import record_path


@app.command("calibrate")
def calibrate_cmd(
    task: str = task_option(),
    agent: Path = agent_option(),
    policy: Path = policy_option("Ask4Help policy; writes <policy>.calibration.json beside it.", ...),
    success_predictor: Path = success_predictor_option(),
    split: str = split_option(
        "Where the calibration episodes come from: calib (unseen scenes no "
        "training sees and no result reports on) or train-ask (the policy's own training "
        "scenes, which flatter it: what calibrations before 2026-12-22 used) [default: calib, "
        "or train-ask for a task without a calib split].",
        default=None,
    ),
    episodes: int = episodes_option(
        "Calibration episodes, spread over the split's scenes (about 400 are needed for a 0.9-confidence bound "
        "to clear 0.95 success; ObjectNav's calib has 400 fixed episodes, 20 scenes x 20).",
        CALIBRATION_EPISODES,
        max=100_000,
    ),
    seed: int = seed_option(),
    oracle: bool = oracle_option(
        "Also trace the hindsight takeover oracle on the "
        "same episodes and print each success level's calibrated help over the oracle's "
        "(compares policies without touching val)."
    ),
    workers: int = workers_option(
        "Processes measuring the configurations (and tracing the oracle's episodes) in parallel (same result as 1)."
    ),
    engine: str = engine_option(),
    thresholds: bool = thresholds_option(
        "Also measure every configuration "
        "at each ask threshold (ask exactly when P(expert) > t, for t = "
        + ", ".join(f"{t:g}" for t in DEFAULT_THRESHOLDS)
        + "): operating points "
        "between the configurations, which --max-help and --target-success then pick "
        "from too (10x the work)."
    ),
    threshold: list[float] = typer.Option(
        None,
        help="An ask threshold to measure instead of those of --thresholds, "
        "strictly between 0 and 1; repeatable. For a policy whose P(expert) "
        'saturates, e.g. 0.999 and 0.9999 (README, "Between configurations").',
    ),
    extend: bool = typer.Option(
        False,
        "--extend/--no-extend",
        help="Keep the rows of the calibration beside the "
        "policy and measure only the operating points it lacks (e.g. more --threshold "
        "values): the same file one run measuring them all writes. Its episodes, seed, "
        "engine and weights must be this run's.",
    ),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
    resume: bool = jobs_resume_option("<policy>.calibration.jobs/", "file"),
    lanes_per_job: int = typer.Option(
        None,
        min=1,
        max=1_000_000,
        help="Envs of one job's loop of lanes (points x envs); smaller: more, smaller jobs for more "
        "workers (the same file) [default: 1024].",
    ),
    progress: bool = progress_option(" (on stderr)."),
) -> None:
    """Measure each reward configuration's success and expert proportion on unseen calib scenes (for
    --max-help and --target-success)."""
    from ask4help.evaluation.calibration import (
        calibration_episodes,
        calibration_layout,
        calibration_oracle,
        calibration_split,
        check_extendable,
        load_calibration,
    )
    from ask4help.evaluation.evaluate import evaluation_engine
    from ask4help.evaluation.executor import make_executor
    from ask4help.evaluation.jobs import JobStore, calibration_jobs, jobs_folder
    from ask4help.evaluation.operating_points import check_threshold

    if threshold:
        chosen = tuple(check_threshold(t, "--threshold") for t in threshold)
    else:
        chosen = DEFAULT_THRESHOLDS if thresholds else ()
    path = check_output_file(calibration_path(policy), "--policy")  # beside the policy, before the work
    check_executor(executor, ray_address, workers)
    task_obj = resolve_task(task)
    split = calibration_split(task_obj, split)
    resolved = evaluation_engine(task_obj, engine, None, split)  # refuses what it cannot run, first
    if oracle:
        from ask4help.evaluation.oracle import require_state_io

        require_state_io(task_obj, split)  # before the hours of work, not after them
    files = resolved_model_files(task_obj, ModelFiles(agent, policy, success_predictor))
    problem, net, _ = load_deployment(task_obj, files)
    setup = problem.setup
    checksums = _checksums(problem, net)
    keep = None
    measured = len(
        calibration_episodes(task_obj, episodes, seed, split)
    )  # fewer than asked where the split's list is shorter
    if extend:
        keep = load_calibration(policy, len(setup.rewards.fail_costs))
        if keep is None:
            raise Ask4HelpError(f"--extend: no calibration beside the policy ({path}); run calibrate without --extend")
        check_extendable(keep, episodes=measured, seed=seed, engine=resolved, checksums=checksums, split=split)
    plan = CalibrationPlan(
        episodes=episodes, seed=seed, engine=engine, thresholds=chosen, split=split, lanes_per_job=lanes_per_job
    )
    layout = calibration_layout(problem, plan, keep)
    jobs = calibration_jobs(task, files, layout, plan)
    store = JobStore(jobs_folder(path), resume=resume)
    trace = None
    if oracle and not (keep and "oracle" in keep):  # traced here, on the local executor

        def trace(tick):
            return calibration_oracle(problem, episodes, seed, make_executor(workers), progress=tick, split=split)

    runner, fn = _job_runner(executor, ray_address, workers, problem, net, jobs)
    if jobs:  # what the engine looks up (3D frames), built once before the jobs' workers fork
        from ask4help.evaluation.executor import warm_engine

        warm_engine(layout.problem.task, layout.split, layout.engine, runner)
    try:
        result = _measure(runner, fn, jobs, layout, store, progress, trace)
    finally:
        if hasattr(runner, "close"):
            runner.close()
    result.update(checksums)
    if success_predictor is not None:
        result["success_predictor"] = record_path(success_predictor)
    if keep and "oracle" in keep:
        result["oracle"] = keep["oracle"]  # the same episodes and seed: the same traces
    elif "oracle" in result:
        result["oracle"] = result.pop("oracle")  # last, as before
    write_text_atomic(path, json.dumps(result, indent=1) + "\n")
    store.remove()  # the file holds every job's rows now
    _print_configs(result)
    if "oracle" in result:
        _print_oracle_ratios(result)
    typer.echo(f"wrote {path}")


def _measure(runner, fn, jobs, layout, store, progress: bool, oracle=None) -> dict:
    """The calibration of ``layout`` from its ``jobs`` run by ``runner``, and ``oracle(progress)``'s
    traces where given, under one progress bar per kind of work."""
    from ask4help.evaluation.calibration import merge_calibration
    from ask4help.evaluation.jobs import run_jobs

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False, disable=not progress) as bar:
        rows = bar.add_task("operating points", total=sum(len(c) for c in layout.chunks))
        traces = bar.add_task("oracle traces", total=len(layout.episodes), visible=oracle is not None)
        done = [0]

        def tick(k, job_rows):
            done[0] += 1
            bar.update(rows, description=f"operating points (job {done[0]}/{len(jobs)})")
            bar.advance(rows, len(job_rows))

        result = merge_calibration(layout, run_jobs(fn, jobs, runner, store, tick))
        if oracle is not None:
            result["oracle"] = oracle(lambda k: bar.advance(traces, 1))
    return result


def _checksums(problem, net) -> dict:
    from ask4help.agents.base import weights_checksum

    checksums = {"policy_checksum": weights_checksum(net), "agent_checksum": weights_checksum(problem.agent)}
    if problem.success_predictor is not None:
        checksums["success_predictor_checksum"] = weights_checksum(problem.success_predictor)
    return checksums


def _job_runner(executor: str, ray_address, workers: int, problem, net, jobs) -> tuple:
    """``(executor, fn)``: on Ray, :func:`ask4help.evaluation.jobs.run_job` as Ray tasks (each loads
    the checkpoints its job names; connected here, before any work); locally, the policy loaded here
    measures each job's points (in forked processes with --workers)."""
    from ask4help.evaluation.calibration import measure_chunk
    from ask4help.evaluation.executor import make_executor

    if executor == "local" or not jobs:  # nothing to measure (--extend, --resume): no cluster to start
        return make_executor(workers), lambda job: measure_chunk(problem, net, job.plan, job.points)
    from ask4help.evaluation.jobs import run_job
    from ask4help.evaluation.ray_executor import RayExecutor, user_module_env

    refs = [jobs[0].task, jobs[0].agent.ref]
    return RayExecutor(ray_address, user_module_env(refs)), run_job


def _print_configs(calibration: dict) -> None:
    """The calibrated configurations (sampled decisions): success and expert proportion."""
    rows = [r for r in calibration["configs"] if "ask_threshold" not in r]
    typer.echo(f"calibrated configurations on {calibration['episodes']} {calibration['split']} episodes:")
    table = Table()
    for col in ("configuration", "success %", "EP %"):
        table.add_column(col)
    for r in rows:
        table.add_row(str(r["reward_config"]), f"{100 * r['success']:.1f}", f"{100 * r['expert_proportion']:.1f}")
    table_console().print(table)
    thresholded = len(calibration["configs"]) - len(rows)
    if thresholded:
        typer.echo(f"and {thresholded} operating points at an ask threshold (in the file)")


def _print_oracle_ratios(calibration: dict) -> None:
    from ask4help.evaluation.calibration import largest_success_gap, oracle_ratios

    table = Table(title=f"help needed on {calibration['episodes']} {calibration['split']} episodes")
    for col in ("success", "Ask4Help EP %", "oracle EP %", "Ask4Help / oracle"):
        table.add_column(col)
    pct = lambda v: "never" if v is None else f"{100 * v:.1f}"  # noqa: E731
    for r in oracle_ratios(calibration):
        table.add_row(
            f"{100 * r['success']:.0f}%",
            pct(r["ask4help"]),
            pct(r["oracle"]),
            "n/a" if r["ratio"] is None else f"{r['ratio']:.2f}x",
        )
    table_console().print(table)
    lo, hi = largest_success_gap(calibration)
    typer.echo(f"largest success gap between neighbouring operating points: {100 * lo:.1f}% -> {100 * hi:.1f}%")
