"""``ask4help sweep``, ``ask4help demo``, ``ask4help report`` and ``ask4help calibrate``."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ask4help.cli.app import app
from ask4help.cli.common import AGENT_HELP, ENGINE_HELP, MAX_SEED, TASK_HELP, path_arg, resolve_task
from ask4help.config import DEMO_SWEEP, CalibrationPlan, SweepConfig
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.calibration import CALIBRATION_EPISODES, calibrate, calibration_path
from ask4help.evaluation.episodes import select_episodes, spread
from ask4help.evaluation.operating_points import DEFAULT_THRESHOLDS
from ask4help.evaluation.report import findings, read_results, write_report, write_results
from ask4help.evaluation.sweep import (
    Ablation,
    SweepInputs,
    count_points,
    describe_inputs,
    run_sweep,
)
from ask4help.help.loading import (
    ModelFiles,
    default_policy_path,
    load_agent_or_default,
    load_deployment,
    load_policy_or_default,
)
from ask4help.help.problem import HelpProblem
from ask4help.outputs import check_output_dir, check_output_file, write_text_atomic
from ask4help.shipped import record_path
from ask4help.tasks import Task


def _split_episodes(task, split: str, episodes: int | None, seed: int):
    """A sweep's episodes of ``split``: ``episodes`` spread over its fixed list, or drawn by seed."""
    if task.has_fixed_episodes(split):
        return spread(select_episodes(task, split), episodes)
    return select_episodes(task, split, limit=episodes, seed=seed)


def _sweep(
    task,
    split,
    agent,
    policy,
    out,
    cfg: SweepConfig,
    episodes,
    predictor_policy,
    success_predictor,
    budget_policy,
    title: str,
    workers: int = 1,
    ablation_policies=(),
) -> dict:
    task_ref, task_obj = (task.name, task) if isinstance(task, Task) else (task, resolve_task(task))
    task_obj.check_split(split)
    for other in cfg.deploy_splits:
        if other not in task_obj.splits:
            raise UnknownChoiceError("--deploy-on", other, task_obj.splits)
        if other == split:
            raise Ask4HelpError(f"--deploy-on {other} is the sweep's own --split; give another split (e.g. test)")
    check_output_dir(out)  # before the work: a sweep can take half an hour
    task = task_obj.name
    frozen, agent_path = load_agent_or_default(task_obj, agent)
    net, setup, _ = load_policy_or_default(task_obj, policy, frozen)
    chosen = _split_episodes(task_obj, split, episodes, cfg.seed)
    from ask4help.evaluation.calibration import load_calibration

    inputs = SweepInputs(
        problem=HelpProblem(task_obj, setup, frozen),
        policy=net,
        episodes=chosen,
        split=split,
        calibration=load_calibration(policy or default_policy_path(task_obj), len(setup.rewards.fail_costs)),
    )
    for other in cfg.deploy_splits:
        inputs.deploy_episodes[other] = _split_episodes(task_obj, other, episodes, cfg.seed)
    if cfg.deploy_splits and inputs.calibration is None:
        raise Ask4HelpError(
            "--deploy-on measures the --max-help / --target-success rows, which need the policy's "
            "calibration: run ask4help calibrate first"
        )
    if predictor_policy is not None:
        from ask4help.help.success_predictor import load_success_predictor

        if success_predictor is None:
            raise Ask4HelpError("--predictor-policy needs --success-predictor FILE")
        pred = load_success_predictor(success_predictor, task, frozen.belief_size)
        net_p, setup_p, _ = load_policy_or_default(task_obj, predictor_policy, frozen, pred)
        inputs.ablations.append(Ablation(describe_inputs(setup_p), net_p, setup_p, pred))
    for path in ablation_policies:
        net_a, setup_a, meta_a = load_policy_or_default(task_obj, path, frozen)
        start = (meta_a.get("extra") or {}).get("init_from") or ""
        tuned = f", fine-tuned from {Path(start.removeprefix('shipped:')).stem}" if start else ""
        inputs.ablations.append(Ablation(describe_inputs(setup_a) + tuned, net_a, setup_a))
    labels = [a.label for a in inputs.ablations]
    if len(set(labels)) < len(labels):
        raise Ask4HelpError(f"two ablation policies read the same inputs ({', '.join(labels)}): give each once")
    if budget_policy is not None:
        inputs.budget_policy, inputs.budget_setup, _ = load_policy_or_default(task_obj, budget_policy, frozen)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
        job = bar.add_task(title, total=count_points(inputs, cfg))

        def tick(label):
            bar.update(job, description=f"{title}: {label}")
            bar.advance(job, 1)

        inputs.progress = tick
        results = run_sweep(inputs, cfg, workers=workers)
    from ask4help.runs import SweepRun, run_to_dict

    run = SweepRun(
        task=task_ref,
        split=split,
        agent=agent_path,
        policy=record_path(policy or default_policy_path(task_obj)),
        sweep=cfg,
        episodes=episodes,
        predictor_policy=record_path(predictor_policy),
        success_predictor=record_path(success_predictor),
        budget_policy=record_path(budget_policy),
        ablation_policies=tuple(record_path(p) for p in ablation_policies),
    )
    meta = {
        "task": task,
        "split": split,
        "agent": agent_path,
        "policy": run.policy,
        "episodes": len(chosen),
        "repeats": cfg.repeats,
        "seed": cfg.seed,
        "fail_costs": [round(c, 3) for c in setup.rewards.fail_costs],
        "plot_metrics": list(task_obj.report.plot_metrics),
    }
    write_results(out, results, {**meta, "run": run_to_dict(run)})
    write_report(out, results, meta, findings(results), inputs.calibration)
    return results


def _print_points(results: dict, metrics: list[str]) -> None:
    from ask4help.evaluation.report import metric_label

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
    Console().print(table)
    for line in findings(results):
        typer.echo(line)


@app.command()
def sweep(
    task: str = typer.Option("objectnav", help=TASK_HELP + "."),
    split: str = typer.Option("val", help="Split to evaluate on."),
    out: Path = typer.Option(
        ..., parser=path_arg, help="Output directory for results.json/.csv, plots and report.md."
    ),
    agent: Path = typer.Option(None, parser=path_arg, help=AGENT_HELP + " [default: the task's shipped one]."),
    policy: Path = typer.Option(None, parser=path_arg, help="Ask4Help policy [default: shipped]."),
    repeats: int = typer.Option(SweepConfig.repeats, min=1, max=1000, help="Repeats per point (different seeds)."),
    episodes: int = typer.Option(None, min=1, help="Use N episodes spread over the split's scenes [default: all]."),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="Seed of the first repeat."),
    predictor_policy: Path = typer.Option(
        None, parser=path_arg, help="Ablation: a policy trained with the success predictor."
    ),
    success_predictor: Path = typer.Option(None, parser=path_arg, help="The success predictor that policy reads."),
    budget_policy: Path = typer.Option(None, parser=path_arg, help="A policy trained under the 20-step help budget."),
    ablation_policy: list[Path] = typer.Option(
        None, help="Ablation: another policy (other inputs) over the same configurations; repeatable."
    ),
    grid: str = typer.Option(
        "paper",
        help="paper: all 30 configs, 10 p, 10 eps, 4x4 M x N; reduced: configs 0, 1, "
        "3, 6, 9, 14, 19, 29, 5 p, 5 eps, 2x2 M x N (the demo's grid, but the "
        "demo picks its 8 configs from the calibration).",
    ),
    workers: int = typer.Option(
        1, min=1, max=256, help="Processes evaluating points in parallel (same results as 1)."
    ),
    agent_noise: str = typer.Option(
        "batch",
        help="batch (one generator for all envs) or episode (each episode its "
        "own agent randomness, the same under every helper; adds over_ask, twice the cost).",
    ),
    deploy_on: list[str] = typer.Option(
        None,
        help="Also measure the deployment rows (--max-help / --target-success, "
        "chosen on the calibration) on this split, e.g. test; repeatable.",
    ),
    engine: str = typer.Option("auto", help=ENGINE_HELP),
    threshold_points: int = typer.Option(
        SweepConfig.threshold_points,
        min=0,
        max=1000,
        help="Also sweep up to N "
        "Ask4Help points at an ask threshold: those on the frontier of the policy's "
        "calibration (calibrate --thresholds), spread over success; 0: none.",
    ),
    gap_points: int = typer.Option(
        SweepConfig.gap_points,
        min=0,
        max=1000,
        help="Then up to N more thresholded "
        "frontier points, each filling the widest gap of calibrated success left between "
        "the swept points (with --threshold-points > 0).",
    ),
    pick_thresholds: bool = typer.Option(
        False,
        "--pick-thresholds/--no-pick-thresholds",
        help="The deployment rows: "
        "let --max-help / --target-success pick thresholded points too (as "
        "evaluate --pick-thresholds); off: configurations only.",
    ),
    selection: str = typer.Option(
        "auto",
        help="The deployment rows: how they pick (as evaluate --selection): bound, "
        "held-out, or auto (held-out with --pick-thresholds, else bound).",
    ),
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

    task_obj = resolve_task(task)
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
    )
    results = _sweep(
        task,
        split,
        agent,
        policy,
        out,
        cfg,
        episodes,
        predictor_policy,
        success_predictor,
        budget_policy,
        "sweep",
        workers,
        ablation_policy or (),
    )
    _print_points(results, list(task_obj.report.plot_metrics))
    typer.echo(f"wrote {out}/results.json, results.csv, the plots and report.md")


def _ships_policy(task: Task) -> bool:
    path = default_policy_path(task)
    return path is not None and path.is_file()


@app.command()
def demo(
    task: list[str] = typer.Option(
        None,
        help="Task(s) to demo [default: every built-in task that ships an Ask4Help "
        "policy]; repeatable, each into OUT/<task>/.",
    ),
    out: Path = typer.Option(Path("ask4help-demo"), parser=path_arg, help="Output directory."),
    episodes: int = typer.Option(
        None,
        min=1,
        help="Val episodes per task, spread over its scenes [default: the "
        "task's demo size, ReportSpec.demo_episodes].",
    ),
    repeats: int = typer.Option(DEMO_SWEEP.repeats, min=1, max=1000, help="Repeats per point."),
    workers: int = typer.Option(
        None,
        min=1,
        max=256,
        help="Processes evaluating points in parallel (same results "
        "as 1) [default: the CPU cores this process may use, "
        "at most 8].",
    ),
) -> None:
    """The main job: for each task, a reduced success-versus-help sweep on val with the shipped
    checkpoints (OUT/<task>/: results, plots, report.md; 8 Ask4Help configurations spread over the
    frontier of the policy's calibration) and a few replays (GIFs) of the shipped policy at
    --target-success 0.9."""
    from ask4help.evaluation.replay import demo_replays
    from ask4help.tasks import builtin_task_names

    shipping = [name for name in builtin_task_names() if _ships_policy(resolve_task(name))]
    tasks = [resolve_task(name) for name in dict.fromkeys(task or shipping)]
    for t in tasks:  # every task is checked before the first one runs for minutes
        if not _ships_policy(t):
            raise Ask4HelpError(
                f"task {t.name!r} ships no Ask4Help policy to demo; expected one of "
                f"{', '.join(shipping)} (or run `ask4help sweep --task {t.name} --policy FILE`)"
            )
        check_output_dir(out / t.name)
    cfg = replace(DEMO_SWEEP, repeats=repeats)
    workers = workers or min(8, len(os.sched_getaffinity(0)))
    for t in tasks:
        where = out / t.name
        results = _sweep(
            t,
            "val",
            None,
            None,
            where,
            _demo_grid(t, cfg),
            episodes or t.report.demo_episodes,
            None,
            None,
            None,
            f"demo {t.name}",
            workers,
        )
        _print_points(results, list(t.report.plot_metrics))
        index = demo_replays(where / "replays", t)
        typer.echo(f"wrote {where}/results.json, results.csv, the plots, report.md, and replays in {index}")


def _demo_grid(task, cfg: SweepConfig) -> SweepConfig:
    """The demo's grid for a task: its Ask4Help configurations spread over the shipped policy's
    calibrated frontier (calib or train-ask scenes, never val) when it has a calibration, else the grid's own."""
    from ask4help.evaluation.calibration import load_calibration, spread_configs

    calibration = load_calibration(default_policy_path(task))
    if calibration is None:
        return cfg
    return replace(cfg, reward_configs=spread_configs(calibration, len(cfg.reward_configs)))


def _recorded_calibration(meta: dict) -> dict | None:
    """The calibration beside the sweep's recorded policy, when it is there and readable."""
    from ask4help.evaluation.calibration import load_calibration
    from ask4help.shipped import resolve_recorded

    policy = meta.get("policy")
    if not isinstance(policy, str):
        return None
    try:
        return load_calibration(resolve_recorded(policy))
    except Ask4HelpError:
        return None


@app.command("report")
def report_cmd(
    results: Path = typer.Argument(..., parser=path_arg, help="A sweep's output directory (holding results.json)."),
) -> None:
    """Re-render report.md and the plots of a sweep from its results.json (no evaluation)."""
    path = results / "results.json"
    if not path.is_file():
        raise Ask4HelpError(f"no results.json in {results} (expected the --out directory of ask4help sweep)")
    tables, meta = read_results(path)
    check_output_dir(results, "report")
    write_report(results, tables, meta, findings(tables), _recorded_calibration(meta))
    typer.echo(f"wrote {results}/report.md and the plots")


@app.command("calibrate")
def calibrate_cmd(
    task: str = typer.Option("objectnav", help=TASK_HELP + "."),
    agent: Path = typer.Option(None, parser=path_arg, help=AGENT_HELP + " [default: the task's shipped one]."),
    policy: Path = typer.Option(
        ..., parser=path_arg, help="Ask4Help policy; writes <policy>.calibration.json beside it."
    ),
    success_predictor: Path = typer.Option(
        None, parser=path_arg, help="The success predictor the policy reads (if it was trained with one)."
    ),
    split: str = typer.Option(
        None,
        help="Where the calibration episodes come from: calib (unseen scenes no "
        "training sees and no result reports on) or train-ask (the policy's own training "
        "scenes, which flatter it: what calibrations before 2026-12-22 used) [default: calib, "
        "or train-ask for a task without a calib split].",
    ),
    episodes: int = typer.Option(
        CALIBRATION_EPISODES,
        min=1,
        max=100_000,
        help="Calibration episodes, spread over "
        "the split's scenes (about 400 are needed for a 0.9-confidence bound to clear 0.95 "
        "success; ObjectNav's calib has 400 fixed episodes, 20 scenes x 20).",
    ),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="Seed."),
    oracle: bool = typer.Option(
        False,
        "--oracle/--no-oracle",
        help="Also trace the hindsight takeover oracle on the "
        "same episodes and print each success level's calibrated help over the oracle's "
        "(compares policies without touching val).",
    ),
    workers: int = typer.Option(
        1,
        min=1,
        max=256,
        help="Processes measuring the configurations (and tracing the "
        "oracle's episodes) in parallel (same result as 1).",
    ),
    engine: str = typer.Option("auto", help=ENGINE_HELP),
    thresholds: bool = typer.Option(
        False,
        "--thresholds/--no-thresholds",
        help="Also measure every configuration "
        "at each ask threshold (ask exactly when P(expert) > t, for t = "
        + ", ".join(f"{t:g}" for t in DEFAULT_THRESHOLDS)
        + "): operating points "
        "between the configurations, which --max-help and --target-success then pick "
        "from too (10x the work).",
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
    progress: bool = typer.Option(True, help="Show a progress bar (on stderr)."),
) -> None:
    """Measure each reward configuration's success and expert proportion on unseen calib scenes (for
    --max-help and --target-success)."""
    from ask4help.evaluation.calibration import calibration_split
    from ask4help.evaluation.evaluate import evaluation_engine
    from ask4help.evaluation.operating_points import check_threshold

    if threshold:
        chosen = tuple(check_threshold(t, "--threshold") for t in threshold)
    else:
        chosen = DEFAULT_THRESHOLDS if thresholds else ()
    path = check_output_file(calibration_path(policy), "--policy")  # beside the policy, before the work
    task_obj = resolve_task(task)
    split = calibration_split(task_obj, split)
    resolved = evaluation_engine(task_obj, engine, None, split)  # refuses what it cannot run, first
    if oracle:
        from ask4help.evaluation.oracle import require_state_io

        require_state_io(task_obj, split)  # before the hours of work, not after them
    problem, net, _ = load_deployment(task_obj, ModelFiles(agent, policy, success_predictor))
    frozen, setup, predictor = problem.agent, problem.setup, problem.success_predictor
    from ask4help.agents.base import weights_checksum
    from ask4help.evaluation.calibration import (
        calibration_episodes,
        calibration_oracle,
        check_extendable,
        load_calibration,
    )
    from ask4help.evaluation.executor import make_executor

    checksums = {"policy_checksum": weights_checksum(net), "agent_checksum": weights_checksum(frozen)}
    if predictor is not None:
        checksums["success_predictor_checksum"] = weights_checksum(predictor)
    keep = None
    measured = len(
        calibration_episodes(task_obj, episodes, seed, split)
    )  # fewer than asked where the split's list is shorter
    if extend:
        keep = load_calibration(policy, len(setup.rewards.fail_costs))
        if keep is None:
            raise Ask4HelpError(f"--extend: no calibration beside the policy ({path}); run calibrate without --extend")
        check_extendable(keep, episodes=measured, seed=seed, engine=resolved, checksums=checksums, split=split)
    executor = make_executor(workers)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False, disable=not progress) as bar:
        kept = keep["configs"] if keep else []
        thresholds_all = set(chosen) | {r["ask_threshold"] for r in kept if "ask_threshold" in r}
        rows = bar.add_task(
            "operating points", total=len(setup.rewards.fail_costs) * (1 + len(thresholds_all)) - len(kept)
        )
        reuse_oracle = bool(keep and "oracle" in keep)
        traces = bar.add_task("oracle traces", total=measured, visible=oracle and not reuse_oracle)

        def tick(label):
            bar.update(rows, description=f"operating points: {label}")
            bar.advance(rows, 1)

        plan = CalibrationPlan(episodes=episodes, seed=seed, engine=engine, thresholds=chosen, split=split)
        result = calibrate(problem, net, plan, executor=executor, progress=tick, keep=keep)
        result.update(checksums)
        if success_predictor is not None:
            result["success_predictor"] = record_path(success_predictor)
        if reuse_oracle:
            result["oracle"] = keep["oracle"]  # the same episodes and seed: the same traces
        elif oracle:
            result["oracle"] = calibration_oracle(
                problem, episodes, seed, executor=executor, progress=lambda k: bar.advance(traces, 1), split=split
            )
    write_text_atomic(path, json.dumps(result, indent=1) + "\n")
    if "oracle" in result:
        _print_oracle_ratios(result)
    typer.echo(f"wrote {path}")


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
    Console().print(table)
    lo, hi = largest_success_gap(calibration)
    typer.echo(f"largest success gap between neighbouring operating points: {100 * lo:.1f}% -> {100 * hi:.1f}%")
