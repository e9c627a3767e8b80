"""``ask4help sweep`` and ``ask4help demo``."""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ask4help.cli.app import app
from ask4help.cli.common import (
    POLICY_AGENT_DEFAULT,
    agent_noise_option,
    agent_option,
    check_executor,
    engine_option,
    episodes_option,
    executor_option,
    jobs_resume_option,
    path_option,
    pick_thresholds_option,
    policy_option,
    ray_address_option,
    repeats_option,
    resolve_task,
    seed_option,
    selection_option,
    split_option,
    success_predictor_option,
    task_option,
    workers_option,
)
from ask4help.cli.output import table_console
from ask4help.config import DEMO_SWEEP, SweepConfig
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.plots import metric_label
from ask4help.evaluation.report import findings, write_report, write_results
from ask4help.evaluation.sweep import count_points, run_sweep
from ask4help.evaluation.sweep_inputs import (
    SweepFiles,
    check_sweep_splits,
    check_threshold_points,
    load_sweep_inputs,
    sweep_meta,
)
from ask4help.help.loading import default_policy_path
from ask4help.outputs import check_output_dir
from ask4help.tasks import Task


@dataclass(frozen=True)
class _How:
    """How a sweep runs: its progress bar's title, its worker processes, whether its (reduced)
    grid is fitted to the policy and the agent first (:func:`ask4help.evaluation.grid_fit.fit_grid`;
    or the grid already fitted: ``(config, description)``), the Ray executor its jobs run on (None:
    this machine's ``workers``), and whether it reuses the jobs' results an interrupted run kept
    (``--resume``)."""

    title: str
    workers: int = 1
    fit: bool | tuple[SweepConfig, str] = False
    ray: object = None
    resume: bool = False


def _ray_executor(executor: str, ray_address: str | None, task_refs, files: SweepFiles) -> object:
    """The Ray executor of ``--executor ray`` (connected now, before the work), carrying to the
    workers the user's modules the sweeps of ``task_refs`` need (each ``--task``, and the agent
    given or recorded by the policy); None for ``local``."""
    if executor != "ray":
        return None
    from ask4help.evaluation.ray_executor import RayExecutor, user_module_env
    from ask4help.help.loading import ModelFiles, resolved_model_files

    refs = []
    for ref in task_refs:
        agent = resolved_model_files(resolve_task(ref), ModelFiles(files.agent, files.policy)).agent
        refs += [str(ref), str(agent)]
    return RayExecutor(ray_address, user_module_env(refs))


def _sweep(task, split: str, files: SweepFiles, out: Path, cfg: SweepConfig, episodes, how: _How) -> dict:
    task_ref, task_obj = (task.name, task) if isinstance(task, Task) else (task, resolve_task(task))
    title, workers = how.title, how.workers
    check_sweep_splits(task_obj, split, cfg)
    check_output_dir(out)  # before the work: a sweep can take half an hour
    inputs, agent_path = load_sweep_inputs(task_obj, split, files, cfg, episodes)
    if how.fit is True:
        from ask4help.evaluation.grid_fit import fit_grid

        typer.echo(f"{title}: fitting the reduced grid to the policy and the agent ...", err=True)
        fitted = fit_grid(inputs, cfg, workers=workers)
        cfg = fitted.cfg
        typer.echo(f"{title}: {fitted.describe()}", err=True)
    elif how.fit:
        cfg, described = how.fit
        typer.echo(f"{title}: {described}", err=True)
    from ask4help.evaluation.executor import make_executor
    from ask4help.evaluation.jobs import JobStore
    from ask4help.evaluation.sweep_jobs import SweepSource, job_measure, local_runner

    # the jobs as data (the same whatever runs them), their results kept in OUT/jobs/ until the end
    source = SweepSource.of(task_ref, split, episodes, cfg, files)
    store = JobStore(out / JOBS_FOLDER, resume=how.resume)
    if how.ray is not None:
        measure = job_measure(source, how.ray, store)
    else:
        measure = job_measure(source, make_executor(workers), store, local_runner(inputs))
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
        job = bar.add_task(title, total=count_points(inputs, cfg))

        def tick(label):
            bar.update(job, description=f"{title}: {label}")
            bar.advance(job, 1)

        inputs.progress = tick
        results = run_sweep(inputs, cfg, workers=workers, measure_jobs=measure)
    meta, run = sweep_meta(task_ref, inputs, files, cfg, episodes, agent_path)
    write_results(out, results, {**meta, "run": run})
    # with the run, as `ask4help report` reads it back (the deployment tables name how they picked)
    write_report(out, results, {**meta, "run": run}, findings(results), inputs.calibration)
    store.remove()  # results.json holds every job's rows now
    return results


JOBS_FOLDER = "jobs"  # OUT/jobs/: each job's results while a sweep runs (sweep --resume reads them)


def _print_points(results: dict, metrics: list[str]) -> None:
    table = Table(title="success vs help (mean over repeats)")
    for col in ("method", "param", "EP %", "SR %", *(f"{metric_label(m)} %" for m in metrics), "EA"):
        table.add_column(col)
    for p in sorted(results["points"], key=lambda r: (r["method"], r["expert_proportion"])):
        table.add_row(
            p["method"],
            str(p["param"]),
            f"{100 * p['expert_proportion']:.1f}",
            f"{100 * p['success']:.1f}",
            *(f"{100 * p[m]:.1f}" if m in p else "n/a" for m in metrics),
            f"{p['expert_actions']:.1f}",
        )
    table_console().print(table)
    for line in findings(results):
        typer.echo(line)


@app.command()
def sweep(
    task: str = task_option(),
    split: str = split_option("Split to evaluate on."),
    out: Path = path_option("Output directory for results.json/.csv, plots and report.md.", ...),
    agent: Path = agent_option(),
    policy: Path = policy_option("Ask4Help policy [default: shipped]."),
    repeats: int = repeats_option("Repeats per point (different seeds).", SweepConfig.repeats),
    episodes: int = episodes_option("Use N episodes spread over the split's scenes [default: all]."),
    seed: int = seed_option("Seed of the first repeat."),
    predictor_policy: Path = policy_option("Ablation: a policy trained with the success predictor."),
    success_predictor: Path = success_predictor_option("The success predictor that policy reads."),
    budget_policy: Path = policy_option("A policy trained under the 20-step help budget."),
    ablation_policy: list[Path] = typer.Option(
        None, help="Ablation: another policy (other inputs) over the same configurations; repeatable."
    ),
    grid: str = typer.Option(
        "paper",
        help="paper: all 30 configs, 10 p, 10 eps, 4x4 M x N; reduced (the demo's): 8 configs spread over the "
        "frontier of the policy's calibration (leaving out those that never ask), 5 p, 5 eps and 2x2 M x N "
        "spread over the help they cost this agent on a few calibration-split episodes.",
    ),
    workers: int = workers_option("Processes evaluating points in parallel (same results as 1)."),
    agent_noise: str = agent_noise_option(
        "episode (common random numbers: each episode's draws its own, the same under every "
        "helper; adds over_ask) or batch (one generator for all envs, as in training)."
    ),
    deploy_on: list[str] = typer.Option(
        None,
        help="Also measure the deployment rows (--max-help / --target-success, "
        "chosen on the calibration) on this split, e.g. test; repeatable.",
    ),
    engine: str = engine_option(),
    threshold_points: int = typer.Option(
        None,
        min=0,
        max=1000,
        help="Also sweep up to N "
        "Ask4Help points at an ask threshold: those on the frontier of the policy's "
        "calibration (calibrate --thresholds), spread over success; 0: none; a policy without them is "
        f"refused [default: {SweepConfig.threshold_points} where the calibration has them, else none and a warning].",
    ),
    gap_points: int = typer.Option(
        SweepConfig.gap_points,
        min=0,
        max=1000,
        help="Then up to N more thresholded "
        "frontier points, each filling the widest gap of calibrated success left between "
        "the swept points (with --threshold-points > 0).",
    ),
    pick_thresholds: bool = pick_thresholds_option(
        "The deployment rows: let --max-help / --target-success pick thresholded points too (as "
        "evaluate --pick-thresholds); off: configurations only."
    ),
    selection: str = selection_option(
        "The deployment rows: how they pick (as evaluate --selection): bound, "
        "held-out, or auto (held-out with --pick-thresholds, else bound)."
    ),
    max_help_rule: str = typer.Option(
        SweepConfig.max_help_rule,
        help="The --max-help rows: how they pick (as evaluate --max-help-rule): bound (an upper confidence "
        "bound of the calibrated help <= F, at SweepConfig.confidence) or estimate (the point estimate).",
    ),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
    resume: bool = jobs_resume_option("OUT/jobs/ (the same --out)", "results.json"),
) -> None:
    """The full success-versus-help sweep: Ask4Help configs, NH over p, MC over eps, none, expert."""
    from ask4help.help.terms import AGENT_NOISE

    grids = {"paper": SweepConfig(), "reduced": DEMO_SWEEP}
    if grid not in grids:
        raise UnknownChoiceError("--grid", grid, grids)
    if agent_noise not in AGENT_NOISE:
        raise UnknownChoiceError("--agent-noise", agent_noise, AGENT_NOISE)
    from ask4help.evaluation.evaluate import evaluation_engine
    from ask4help.evaluation.selection import resolve_selection

    resolve_selection(selection, pick_thresholds)
    from ask4help.evaluation.selection import resolve_max_help_rule

    resolve_max_help_rule(max_help_rule, None)
    check_executor(executor, ray_address, workers)

    task_obj = resolve_task(task)
    note = check_threshold_points(task_obj, task, policy, threshold_points)  # before the work
    if note:
        typer.echo(f"warning: {note}", err=True)
    threshold_points = SweepConfig.threshold_points if threshold_points is None else threshold_points
    known = task_obj.splits  # (an unknown split gets its own error below)
    for s in (split, *(deploy_on or ())):
        evaluation_engine(task_obj, engine, None, s if s in known else None)  # a bad --engine fails before the minutes
    cfg = replace(
        grids[grid],
        repeats=repeats,
        seed=seed,
        agent_noise=agent_noise,
        engine=engine,
        threshold_points=threshold_points,
        gap_points=gap_points,
        deploy_thresholds=pick_thresholds,
        deploy_selection=selection,
        deploy_splits=tuple(dict.fromkeys(deploy_on or ())),
        max_help_rule=max_help_rule,
    )
    files = SweepFiles(agent, policy, predictor_policy, success_predictor, budget_policy, tuple(ablation_policy or ()))
    ray = _ray_executor(executor, ray_address, (task,), files)
    try:
        how = _How("sweep", workers, fit=grid == "reduced", ray=ray, resume=resume)
        results = _sweep(task, split, files, out, cfg, episodes, how)
    finally:
        if ray is not None:
            ray.close()
    _print_points(results, list(task_obj.report.plot_metrics))
    typer.echo(f"wrote {out}/results.json, results.csv, the plots and report.md")


def _ships_policy(task: Task) -> bool:
    path = default_policy_path(task)
    return path is not None and path.is_file()


def _check_demo_task(ref: str, task: Task, files: SweepFiles, shipping: list[str]):
    """The deployment rule of the task's replays (:func:`ask4help.evaluation.replay.demo_rule`), or a
    refusal (one line, before any task runs) of a task the demo cannot run: no policy (none given,
    none shipped), no val split, or a policy without the calibration the replays deploy from."""
    from ask4help.evaluation.calibration import calibration_path, load_calibration
    from ask4help.evaluation.replay import demo_rule

    policy = files.policy or default_policy_path(task)
    if policy is None or not policy.is_file():
        raise Ask4HelpError(
            f"task {task.name!r} ships no Ask4Help policy to demo; pass --policy FILE (ask4help train --task {ref} "
            f"--agent AGENT --out RUN writes RUN/model.safetensors), or demo one of {', '.join(shipping)}"
        )
    task.check_split("val")
    calibration = load_calibration(policy)
    if calibration is None:
        raise Ask4HelpError(
            f"the demo's replays deploy --target-success from the policy's calibration, and {policy} has none "
            f"({calibration_path(policy).name}); run `ask4help calibrate --task {ref} --policy {policy}` first"
        )
    rule, note = demo_rule(calibration)
    if note:
        typer.echo(f"warning: {task.name}: {note}", err=True)
    return rule


@app.command()
def demo(
    task: list[str] = task_option(
        default=None,
        prefix="Task(s) to demo [default: every built-in task that ships an Ask4Help policy]; repeatable, each into "
        "OUT/<task>/. ",
    ),
    out: Path = path_option("Output directory.", Path("ask4help-demo")),
    agent: Path = agent_option(POLICY_AGENT_DEFAULT + " One --task only."),
    policy: Path = policy_option(
        "Ask4Help policy, calibrated (ask4help calibrate) [default: the task's shipped one]. One --task only."
    ),
    episodes: int = episodes_option(
        "Val episodes per task, spread over its scenes [default: the task's demo size, ReportSpec.demo_episodes]."
    ),
    repeats: int = repeats_option("Repeats per point.", DEMO_SWEEP.repeats),
    workers: int = workers_option(
        "Processes evaluating points in parallel (same results as 1) [default: the CPU cores this process may use, "
        "at most 8; with --executor ray, 1].",
        default=None,
    ),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
) -> None:
    """The main job: for each task, a reduced success-versus-help sweep on val (OUT/<task>/: results,
    plots, report.md; the grid of sweep --grid reduced: 8 Ask4Help configurations spread over the
    frontier of the policy's calibration, baselines spread over what they cost the agent) and a few
    replays (GIFs) of the policy at --target-success 0.9. The shipped checkpoints, or a user's task's
    own with --policy (and --agent)."""
    from ask4help.evaluation.background import Background
    from ask4help.help.loading import ModelFiles
    from ask4help.tasks import builtin_task_names

    shipping = [name for name in builtin_task_names() if _ships_policy(resolve_task(name))]
    refs = list(dict.fromkeys(task or shipping))
    if (agent is not None or policy is not None) and len(refs) != 1:
        raise Ask4HelpError(f"--agent and --policy go with one --task, got {len(refs)} tasks")
    check_executor(executor, ray_address, 1 if workers is None else workers)
    files = SweepFiles(agent, policy)
    tasks = [(ref, resolve_task(ref)) for ref in refs]
    rules = {}
    for ref, t in tasks:  # every task is checked before the first one runs for minutes
        rules[ref] = _check_demo_task(ref, t, files, shipping)
        check_output_dir(out / t.name)
    cfg = replace(DEMO_SWEEP, repeats=repeats)
    workers = workers or (1 if executor == "ray" else min(8, len(os.sched_getaffinity(0))))
    # the replays do not need the sweeps: one low-priority process writes them on the core the
    # driver leaves idle between sweeps (forked before Ray connects or any thread starts)
    replays = Background(
        [(ref, partial(_demo_replays, out / t.name, t, ModelFiles(agent, policy), rules[ref])) for ref, t in tasks]
    )
    ray = None
    try:
        fits = {ref: True for ref, _ in tasks}  # on Ray: each in the driver before its sweep
        if executor == "local":
            fits = _fit_grids(tasks, files, cfg, episodes, workers)
        ray = _ray_executor(executor, ray_address, refs, files)
        for ref, t in tasks:
            where = out / t.name
            how = _How(f"demo {t.name}", workers, fit=fits[ref], ray=ray)
            results = _sweep(ref, "val", files, where, *_demo_sweep(t, cfg, episodes), how)
            _print_points(results, list(t.report.plot_metrics))
            index = replays.result(ref)
            typer.echo(f"wrote {where}/results.json, results.csv, the plots, report.md, and replays in {index}")
    finally:
        replays.close()
        if ray is not None:
            ray.close()


def _fit_grids(tasks: list[tuple[str, Task]], files: SweepFiles, cfg: SweepConfig, episodes, workers: int) -> dict:
    """Each demo task's reduced grid fitted to its policy and agent, ``(config, description)`` by
    task reference: the fits at once, one task per worker process (a fit itself runs in one
    process: see :func:`ask4help.evaluation.grid_fit.fit_grid`), the same grids as one by one."""
    from ask4help.evaluation.executor import make_executor

    typer.echo(f"demo: fitting the reduced grids of {len(tasks)} task(s) to their policies and agents ...", err=True)
    fitted = make_executor(min(workers, len(tasks))).map(partial(_fit_grid, files, cfg, episodes), tasks)
    return {ref: fit for (ref, _), fit in zip(tasks, fitted)}


def _fit_grid(files: SweepFiles, cfg: SweepConfig, episodes, task: tuple[str, Task]) -> tuple[SweepConfig, str]:
    from ask4help.evaluation.grid_fit import fit_grid

    _, t = task
    task_cfg, n = _demo_sweep(t, cfg, episodes)
    inputs, _ = load_sweep_inputs(t, "val", files, task_cfg, n)
    fitted = fit_grid(inputs, task_cfg)
    return fitted.cfg, fitted.describe()


def _demo_sweep(task: Task, cfg: SweepConfig, episodes: int | None) -> tuple[SweepConfig, int]:
    """A demo task's sweep configuration (on its demo engine) and val episodes: what its grid is
    fitted for and what its sweep runs."""
    return replace(cfg, engine=task.report.demo_engine), episodes or task.report.demo_episodes


def _demo_replays(where: Path, task: Task, files, rule) -> Path:
    """A demo task's replays, in ``where/replays`` (run in the background process)."""
    from ask4help.evaluation.replay import demo_replays

    return demo_replays(where / "replays", task, files=files, rule=rule)
