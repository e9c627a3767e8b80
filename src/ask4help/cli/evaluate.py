"""``ask4help evaluate``: run a helper with the frozen agent and an expert on a split."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import typer
from rich.table import Table

from ask4help.cli.app import app
from ask4help.cli.common import (
    AGENT_HELP,
    ENGINE_HELP,
    MAX_SEED,
    POLICY_AGENT_DEFAULT,
    TASK_HELP,
    confidence_option,
    path_arg,
    resolve_task,
)
from ask4help.cli.output import emit_json, json_command, json_option, json_out_option, table_console
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.deploy import DeploymentRule, config_for_target
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import aggregate_with_burden, evaluation_engine, run_helper_who
from ask4help.evaluation.helpers import HELPERS, make_expert, make_helper
from ask4help.evaluation.metrics import aggregate_repeats
from ask4help.help.loading import default_policy_path, load_agent_or_default, load_policy_or_default, load_predictor
from ask4help.help.problem import HelpProblem
from ask4help.help.terms import AGENT_NOISE
from ask4help.help.train import HelpSetup
from ask4help.tasks import DRAWN_DEFAULT

TABLE_KEYS = ("success", "spl", "expert_proportion", "expert_actions", "episode_length", "help_requests")


@app.command()
@json_command
def evaluate(
    task: str = typer.Option("objectnav", help=TASK_HELP + "."),
    split: str = typer.Option("val", help="Split: train-agent, train-ask, calib, val or test."),
    helper: str = typer.Option("expert", help=f"Who acts: {', '.join(HELPERS)}."),
    agent: Path = typer.Option(None, parser=path_arg, help=AGENT_HELP + POLICY_AGENT_DEFAULT),
    policy: Path = typer.Option(None, parser=path_arg, help="Ask4Help policy checkpoint [default: the shipped one]."),
    success_predictor: Path = typer.Option(
        None, parser=path_arg, help="The success predictor the policy reads (if it was trained with one)."
    ),
    reward_config: int = typer.Option(
        None, min=0, help="Ask4Help reward configuration i (r_fail = -fail_costs[i], stored in the policy)."
    ),
    max_help: float = typer.Option(
        None,
        min=0.0,
        max=1.0,
        help="Ask4Help: pick the configuration whose calibrated "
        "expert proportion is the largest not above F (with --confidence: "
        "whose upper confidence bound is not above F).",
    ),
    target_success: float = typer.Option(
        None,
        min=0.0,
        max=1.0,
        help="Ask4Help: pick the configuration with the least "
        "calibrated help whose calibration success has a lower confidence bound "
        "(exact binomial) of at least S.",
    ),
    confidence: float = confidence_option(),
    pick_thresholds: bool = typer.Option(
        False,
        "--pick-thresholds/--no-pick-thresholds",
        help="Let --max-help / --target-success pick operating points at an ask threshold too (a calibration "
        "written by calibrate --thresholds); off: configurations only. Measured on ObjectNav val, the cheapest of "
        "300 single bounds broke its promise, hence --selection auto picks thresholded points held-out; the "
        "guarantee covers calibration-like episodes only, hence calibrate on the unseen calib scenes (the default; "
        "on a train-ask calibration the 0.95 pick missed on val and test).",
    ),
    selection: str = typer.Option(
        "auto",
        help="How --max-help / --target-success pick: bound (the least help whose own "
        "bound clears the target), held-out (one half of the calibration episodes orders the "
        "candidates, the other tests them in order: the guarantee holds for the pick however "
        "many candidates), or auto (held-out with --pick-thresholds, else bound).",
    ),
    ask_threshold: float = typer.Option(
        None,
        help="Ask4Help: ask exactly when the policy's P(expert) is above T "
        "(0 < T < 1; a dial between configurations) instead of sampling the "
        "decision [default: sampled, or the calibrated point --max-help / "
        "--target-success chose].",
    ),
    p: float = typer.Option(None, min=0.0, max=1.0, help="Naive Helper: probability of expert help per step."),
    eps: float = typer.Option(None, min=0.0, max=1.0, help="Model Confusion: top-2 probability margin."),
    m: int = typer.Option(None, min=0, max=100_000, help="M x N heuristic: agent steps."),
    n: int = typer.Option(None, min=1, max=100_000, help="M x N heuristic: expert steps (then the episode ends)."),
    budget: int = typer.Option(
        None, min=0, max=100_000, help="The expert is available for at most K steps per episode."
    ),
    expert: str = typer.Option(
        "shortest-path",
        help="Expert: shortest-path (the task's own expert) or corrupted "
        "(CE-eps: a random action with probability --expert-eps).",
    ),
    expert_eps: float = typer.Option(
        None, min=0.0, max=1.0, help="Corrupted expert: probability of a random non-End action."
    ),
    scene: str = typer.Option(None, help="Only episodes in this scene id (e.g. val-3)."),
    category: str = typer.Option(None, help="Only episodes with this target category (e.g. 'red ball')."),
    episodes: int = typer.Option(
        None,
        min=1,
        help="Evaluate only the first N episodes [default: every fixed episode of the split; a split without a "
        f"fixed list: {DRAWN_DEFAULT} episodes drawn by seed].",
    ),
    repeats: int = typer.Option(1, min=1, max=1000, help="Repeat with seeds seed..seed+R-1; adds <key>_std."),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="Seed of the first repeat."),
    envs: int = typer.Option(16, min=1, max=4096, help="Episodes run side by side (batched agent inference)."),
    agent_noise: str = typer.Option(
        "batch",
        help="How the agent's actions are drawn: batch (one generator for all "
        "envs, as in training) or episode (each episode its own, seeded by its place in "
        "the list: the same for every helper; adds over_ask).",
    ),
    engine: str = typer.Option("auto", help=ENGINE_HELP),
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
    if selection != "auto" and max_help is None and target_success is None:
        raise Ask4HelpError("--selection goes with --max-help or --target-success")
    if repeats < 1 or envs < 1:
        raise Ask4HelpError("--repeats and --envs must be at least 1")
    if budget is not None and budget < 0:
        raise Ask4HelpError(f"--budget must be >= 0, got {budget}")
    chosen = select_episodes(task_obj, split, scene=scene, category=category, limit=episodes, seed=seed)
    policy_file = policy if helper == "ask4help" else None  # its recorded agent, where --agent is not given
    frozen, agent_path = load_agent_or_default(task_obj, agent, allow_random=helper == "expert", policy=policy_file)
    task = task_obj.name
    setup, net, predictor = HelpSetup(task=task), None, None
    if helper == "ask4help":
        predictor = load_predictor(task_obj, success_predictor, frozen)
        net, setup, _ = load_policy_or_default(task_obj, policy, frozen, predictor)
        DeploymentRule(reward_config, max_help, target_success, confidence).check_one()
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
            reward_config, ask_threshold = config_for_target(
                problem, net, policy, max_help, target_success, confidence, pick_thresholds, selection
            )
        if reward_config is None:
            raise Ask4HelpError(f"--helper ask4help needs --reward-config I (0..{len(setup.rewards.fail_costs) - 1})")
        if not 0 <= reward_config < len(setup.rewards.fail_costs):
            raise Ask4HelpError(
                f"--reward-config {reward_config} out of range; expected 0..{len(setup.rewards.fail_costs) - 1}"
            )
    elif any(v is not None for v in (reward_config, max_help, target_success, confidence, ask_threshold)):
        raise Ask4HelpError(
            "--reward-config, --max-help, --target-success, --confidence and --ask-threshold are for --helper ask4help"
        )
    if budget is not None:
        setup = replace(setup, loop=replace(setup.loop, budget=budget))
    problem = HelpProblem(task_obj, setup, frozen, success_predictor=predictor, agent_noise=agent_noise)
    runs = []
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
            reward_config=reward_config or 0,
            engine=engine,
        )
        runs.append(aggregate_with_burden(per_episode, who, seed + r))
    results = aggregate_repeats(runs) if repeats > 1 else runs[0]
    results = {"task": task, "split": split, "helper": helper, "agent": agent_path, **results}
    if helper == "ask4help":
        from ask4help.shipped import record_path

        results["policy"] = record_path(policy if policy is not None else default_policy_path(task_obj))
        results["reward_config"] = reward_config
        results["ask_threshold"] = ask_threshold  # None: sampled decisions
    emit_json(results, as_json, json_out)
    if as_json:
        return
    table = Table(title=f"{helper} on {task}/{split} ({results['episodes']} episodes x {repeats})")
    keys = [*TABLE_KEYS, *(k for k in ("handback_success", "over_ask", "idle_share_4") if k in results)]
    for key in keys:
        table.add_column(key)
    table.add_row(*(f"{results[k]:.3f}" for k in keys))
    table_console().print(table)


__all__ = ["evaluate"]
