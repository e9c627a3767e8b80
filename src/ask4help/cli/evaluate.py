"""``ask4help evaluate``: run a helper with the frozen agent and an expert on a split."""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path

import typer
from rich.table import Table

from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_noise_option,
    agent_option,
    alarm_level_option,
    confidence_option,
    engine_option,
    envs_option,
    episodes_option,
    eps_option,
    expert_eps_option,
    expert_option,
    helper_option,
    m_option,
    max_help_option,
    max_help_rule_of,
    max_help_rule_option,
    n_option,
    p_option,
    pick_thresholds_option,
    policy_option,
    repeats_option,
    resolve_task,
    reward_config_option,
    seed_option,
    selection_option,
    split_option,
    success_predictor_option,
    target_success_option,
    task_option,
)
from ask4help.cli.output import emit_json, json_command, json_option, json_out_option, table_console
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.deploy import DeploymentRule, pick_for_target
from ask4help.evaluation.drift import DriftMonitor, alarm_line, check_level, describe_drift
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import aggregate_with_burden, evaluation_engine, run_helper_who
from ask4help.evaluation.helpers import HELPERS, make_expert, make_helper
from ask4help.evaluation.lanes import AskPoint, HelperPoint, LanePlan, run_repeats
from ask4help.evaluation.metrics import aggregate_repeats
from ask4help.help.loading import default_policy_path, load_agent_or_default, load_policy_or_default, load_predictor
from ask4help.help.problem import HelpProblem
from ask4help.help.terms import AGENT_NOISE
from ask4help.help.train import HelpSetup
from ask4help.tasks import DRAWN_DEFAULT

ALARM_EXIT = 3  # the exit status of a run the drift alarm stopped (evaluate --alarm)
TABLE_KEYS = ("success", "spl", "expert_proportion", "expert_actions", "episode_length", "help_requests")


@app.command()
@json_command
def evaluate(
    task: str = task_option(),
    split: str = split_option("Split: train-agent, train-ask, calib, val or test."),
    helper: str = helper_option("expert"),
    agent: Path = agent_option(),
    policy: Path = policy_option(),
    success_predictor: Path = success_predictor_option(),
    reward_config: int = reward_config_option(
        "Ask4Help reward configuration i (r_fail = -fail_costs[i], stored in the policy)."
    ),
    max_help: float = max_help_option(),
    max_help_rule: str = max_help_rule_option(),
    target_success: float = target_success_option(),
    confidence: float = confidence_option(),
    pick_thresholds: bool = pick_thresholds_option(
        "Let --max-help / --target-success pick operating points at an ask threshold too (a calibration "
        "written by calibrate --thresholds); off: configurations only. Measured on ObjectNav val, the cheapest of "
        "300 single bounds broke its promise, hence --selection auto picks thresholded points held-out; the "
        "guarantee covers calibration-like episodes only, hence calibrate on the unseen calib scenes (the default; "
        "on a train-ask calibration the 0.95 pick missed on val and test)."
    ),
    selection: str = selection_option(
        "How --max-help / --target-success pick: bound (the least help whose own "
        "bound clears the target), held-out (one half of the calibration episodes orders the "
        "candidates, the other tests them in order: the guarantee holds for the pick however "
        "many candidates), or auto (held-out with --pick-thresholds, else bound)."
    ),
    ask_threshold: float = typer.Option(
        None,
        help="Ask4Help: ask exactly when the policy's P(expert) is above T "
        "(0 < T < 1; a dial between configurations) instead of sampling the "
        "decision [default: sampled, or the calibrated point --max-help / "
        "--target-success chose].",
    ),
    p: float = p_option(),
    eps: float = eps_option(),
    m: int = m_option(),
    n: int = n_option(),
    budget: int = typer.Option(
        None, min=0, max=100_000, help="The expert is available for at most K steps per episode."
    ),
    expert: str = expert_option(),
    expert_eps: float = expert_eps_option(),
    scene: str = typer.Option(None, help="Only episodes in this scene id (e.g. val-3)."),
    category: str = typer.Option(None, help="Only episodes with this target category (e.g. 'red ball')."),
    episodes: int = episodes_option(
        "Evaluate only the first N episodes [default: every fixed episode of the split; a split without a "
        f"fixed list: {DRAWN_DEFAULT} episodes drawn by seed]."
    ),
    repeats: int = repeats_option("Repeat with seeds seed..seed+R-1; adds <key>_std."),
    seed: int = seed_option("Seed of the first repeat."),
    envs: int = envs_option("Episodes run side by side (batched agent inference).", 16),
    agent_noise: str = agent_noise_option(
        "How the agent's actions are drawn: episode (common random numbers: each episode's "
        "draws its own, the same for every helper, whatever --envs; adds over_ask) or batch (one "
        "generator for all envs, as in training)."
    ),
    engine: str = engine_option(),
    alarm: bool = typer.Option(
        False,
        "--alarm/--no-alarm",
        help="With --target-success / --max-help: stop the run, with a one-line warning on stderr and exit "
        f"status {ALARM_EXIT}, as soon as the drift alarm rejects the calibration's promise (episodes checked "
        "in list order as they finish; the results printed are those of the episodes run). Without it the "
        "drift report is printed after the run.",
    ),
    alarm_level: float = alarm_level_option("drift alarm", "the alarm fires (at any episode)"),
    as_json: bool = json_option(),
    json_out: Path = json_out_option(),
) -> None:
    """Evaluate who-acts-when on a split: success, SPL, expert proportion and the other help metrics."""
    task_obj = resolve_task(task)
    task_obj.check_split(split)
    if agent_noise not in AGENT_NOISE:
        raise UnknownChoiceError("--agent-noise", agent_noise, AGENT_NOISE)
    if helper not in HELPERS:
        raise UnknownChoiceError("helper", helper, HELPERS)
    evaluation_engine(task_obj, engine, None if expert == "shortest-path" else expert, split)  # before any work
    from ask4help.evaluation.selection import resolve_selection

    resolve_selection(selection, pick_thresholds)  # an unknown --selection fails before any work
    help_rule = max_help_rule_of(max_help_rule, max_help)  # an unknown --max-help-rule fails before any work
    if selection != "auto" and max_help is None and target_success is None:
        raise Ask4HelpError("--selection goes with --max-help or --target-success")
    if repeats < 1 or envs < 1:
        raise Ask4HelpError("--repeats and --envs must be at least 1")
    if budget is not None and budget < 0:
        raise Ask4HelpError(f"--budget must be >= 0, got {budget}")
    check_level(alarm_level)
    if alarm and (helper != "ask4help" or (max_help is None and target_success is None)):
        raise Ask4HelpError(
            "--alarm watches a deployment by target: give --helper ask4help and --target-success or --max-help"
        )
    if alarm and repeats > 1:
        raise Ask4HelpError("--alarm watches one run of the episodes: give --repeats 1")
    chosen = select_episodes(task_obj, split, scene=scene, category=category, limit=episodes, seed=seed)
    policy_file = policy if helper == "ask4help" else None  # its recorded agent, where --agent is not given
    frozen, agent_path = load_agent_or_default(task_obj, agent, allow_random=helper == "expert", policy=policy_file)
    task = task_obj.name
    setup, net, predictor, promise, note = HelpSetup(task=task), None, None, None, ""
    if helper == "ask4help":
        predictor = load_predictor(task_obj, success_predictor, frozen)
        net, setup, _ = load_policy_or_default(task_obj, policy, frozen, predictor)
        rule = DeploymentRule(reward_config, max_help, target_success, confidence, max_help_rule=help_rule)
        rule.check()
        if confidence is not None and max_help is None and target_success is None:
            raise Ask4HelpError("--confidence needs --max-help or --target-success")
        if ask_threshold is not None:
            from ask4help.evaluation.operating_points import check_threshold

            check_threshold(ask_threshold)
            if max_help is not None or target_success is not None:
                raise Ask4HelpError(
                    "--ask-threshold goes with --reward-config; --max-help and --target-success "
                    "choose the calibrated threshold themselves"
                )
        if max_help is not None or target_success is not None:
            problem = HelpProblem(task_obj, setup, frozen, success_predictor=predictor)
            picked = pick_for_target(problem, net, policy, rule, pick_thresholds, selection)
            reward_config, ask_threshold, note = picked.reward_config, picked.ask_threshold, picked.note
            promise = picked.promise
        if reward_config is None:
            raise Ask4HelpError(f"--helper ask4help needs --reward-config I (0..{len(setup.rewards.fail_costs) - 1})")
        if not 0 <= reward_config < len(setup.rewards.fail_costs):
            raise Ask4HelpError(
                f"--reward-config {reward_config} out of range; expected 0..{len(setup.rewards.fail_costs) - 1}"
            )
    elif any(
        v is not None for v in (reward_config, max_help, max_help_rule, target_success, confidence, ask_threshold)
    ):
        raise Ask4HelpError(
            "--reward-config, --max-help, --max-help-rule, --target-success, --confidence and --ask-threshold are "
            "for --helper ask4help"
        )
    if budget is not None:
        setup = replace(setup, loop=replace(setup.loop, budget=budget))
    problem = HelpProblem(task_obj, setup, frozen, success_predictor=predictor, agent_noise=agent_noise)
    runs, monitor = [], None if promise is None else DriftMonitor(promise, alarm_level)
    if repeats > 1 and agent_noise == "episode" and expert == "shortest-path":  # the repeats as lanes
        make = partial(make_helper, helper, p, eps, m, n, net, reward_config or 0, ask_threshold)
        point = (
            AskPoint(reward_config, ask_threshold) if helper == "ask4help" else HelperPoint(make, make().reward_config)
        )
        plan = LanePlan(envs=envs, seed=seed, engine=evaluation_engine(task_obj, engine, None, split))
        seeds = [seed + r for r in range(repeats)]
        for r, (rows, who) in enumerate(run_repeats(problem, net, point, chosen, split, seeds, plan)):
            if monitor is not None and r == 0:  # the first repeat's episodes, in list order (no --alarm here)
                for row in rows:
                    monitor.update_row(row)
            runs.append(aggregate_with_burden(rows, who, seed + r))
    else:
        for r in range(repeats):
            chooser = make_helper(helper, p, eps, m, n, net, reward_config or 0, ask_threshold)
            ex = make_expert(expert, expert_eps, seed + r, task_obj)
            ex = None if expert == "shortest-path" else ex  # the task's own: the batched engine may answer
            per_episode, who = run_helper_who(
                replace(problem, expert=ex),
                chooser,
                chosen,
                split,
                num_envs=envs,
                seed=seed + r,
                engine=engine,
                on_episode=None if monitor is None or r > 0 else lambda _, row: monitor.update_row(row) and alarm,
            )
            runs.append(aggregate_with_burden(per_episode, who, seed + r))
    results = aggregate_repeats(runs) if repeats > 1 else runs[0]
    results = {"task": task, "split": split, "helper": helper, "agent": agent_path, **results}
    if helper == "ask4help":
        from ask4help.shipped import record_path

        results["policy"] = record_path(policy if policy is not None else default_policy_path(task_obj))
        results["reward_config"] = reward_config
        results["ask_threshold"] = ask_threshold  # None: sampled decisions
        if note:
            results["deployment"] = note  # what --max-help / --target-success picked, and its bound
    if monitor is not None:  # of the first repeat's episodes, in list order
        results["drift"] = monitor.report()
    stopped = alarm and monitor is not None and monitor.rejected
    if stopped:
        typer.echo(alarm_line(results["drift"]), err=True)
    emit_json(results, as_json, json_out)
    _print_results(results, helper, task, repeats, as_json)
    if stopped:
        raise typer.Exit(ALARM_EXIT)


def _print_results(results: dict, helper: str, task: str, repeats: int, as_json: bool) -> None:
    if as_json:
        return
    if results.get("deployment"):
        typer.echo(results["deployment"])
    table = Table(title=f"{helper} on {task}/{results['split']} ({results['episodes']} episodes x {repeats})")
    keys = [*TABLE_KEYS, *(k for k in ("handback_success", "over_ask", "idle_share_4") if k in results)]
    for key in keys:
        table.add_column(key)
    table.add_row(*(f"{results[k]:.3f}" for k in keys))
    table_console().print(table)
    if "drift" in results:
        typer.echo(describe_drift(results["drift"]) + (" (the first repeat)" if repeats > 1 else ""))


__all__ = ["evaluate"]
