"""``ask4help replay``: watch a helper's episodes as GIFs (the expert's steps framed red)."""

from __future__ import annotations

from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import (
    AGENT_HELP,
    MAX_SEED,
    POLICY_AGENT_DEFAULT,
    TASK_HELP,
    confidence_option,
    max_help_rule_of,
    max_help_rule_option,
    path_arg,
    resolve_task,
)
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.help.loading import load_agent_or_default


@app.command("replay")
def replay(
    task: str = typer.Option("objectnav", help=TASK_HELP + "."),
    split: str = typer.Option("val", help="Split."),
    helper: str = typer.Option("ask4help", help="Who acts: ask4help, none, expert, nh, mc, mn."),
    agent: Path = typer.Option(None, parser=path_arg, help=AGENT_HELP + POLICY_AGENT_DEFAULT),
    policy: Path = typer.Option(None, parser=path_arg, help="Ask4Help policy checkpoint [default: the shipped one]."),
    success_predictor: Path = typer.Option(None, parser=path_arg, help="The success predictor the policy reads."),
    reward_config: int = typer.Option(None, min=0, help="Ask4Help reward configuration i."),
    max_help: float = typer.Option(
        None, min=0.0, max=1.0, help="Ask4Help: the calibrated configuration for at most F help (as evaluate)."
    ),
    max_help_rule: str = max_help_rule_option(),
    target_success: float = typer.Option(
        None, min=0.0, max=1.0, help="Ask4Help: the calibrated configuration with the least help for success S."
    ),
    confidence: float = confidence_option(),
    p: float = typer.Option(None, min=0.0, max=1.0, help="Naive Helper: probability of expert help per step."),
    eps: float = typer.Option(None, min=0.0, max=1.0, help="Model Confusion: top-2 probability margin."),
    m: int = typer.Option(None, min=0, max=100_000, help="M x N heuristic: agent steps."),
    n: int = typer.Option(None, min=1, max=100_000, help="M x N heuristic: expert steps."),
    expert: str = typer.Option("shortest-path", help="Expert: shortest-path or corrupted."),
    expert_eps: float = typer.Option(None, min=0.0, max=1.0, help="Corrupted expert: probability of a random action."),
    episodes: int = typer.Option(5, min=1, max=1000, help="Episodes (spread over the split's scenes)."),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="Episode k is played with seed SEED + k."),
    out: Path = typer.Option(..., parser=path_arg, help="Output directory (GIFs, index.html, replays.json)."),
) -> None:
    """Write one GIF per episode (egocentric view and map, the expert's steps framed red) and an index.html."""
    from ask4help.evaluation.deploy import DeploymentRule, load_ask4help
    from ask4help.evaluation.episodes import study_episodes
    from ask4help.evaluation.helpers import HELPERS, make_expert, make_helper
    from ask4help.evaluation.replay import ReplayPlay, write_helper_replays
    from ask4help.help.loading import ModelFiles
    from ask4help.help.problem import HelpProblem
    from ask4help.help.train import HelpSetup
    from ask4help.outputs import check_output_dir

    if helper not in HELPERS:
        raise UnknownChoiceError("helper", helper, HELPERS)
    task_obj = resolve_task(task)
    chosen, _ = study_episodes(task_obj, split, episodes, seed)
    make_helper(helper, p, eps, m, n, None, 0) if helper != "ask4help" else None  # flags checked before the work
    make_expert(expert, expert_eps, seed, task_obj)
    flags = (reward_config, max_help, max_help_rule, target_success, confidence)
    if helper != "ask4help" and any(v is not None for v in flags):
        raise Ask4HelpError(
            "--reward-config, --max-help, --max-help-rule, --target-success and --confidence are for --helper ask4help"
        )
    rule = DeploymentRule(
        reward_config, max_help, target_success, confidence, max_help_rule=max_help_rule_of(max_help_rule, max_help)
    )
    rule.check()
    check_output_dir(out)
    if helper == "ask4help":
        files = ModelFiles(agent, policy, success_predictor)
        loaded = load_ask4help(task_obj, files, rule)
        if loaded["deployment"]:
            typer.echo(loaded["deployment"])
        problem, agent_path, net, config = (
            loaded["problem"],
            loaded["agent_path"],
            loaded["policy"],
            loaded["reward_config"],
        )
    else:
        frozen, agent_path = load_agent_or_default(task_obj, agent, allow_random=helper == "expert")
        problem, net, config = HelpProblem(task_obj, HelpSetup(task=task_obj.name), frozen), None, 0
    play = ReplayPlay(
        helper,
        lambda: make_helper(helper, p, eps, m, n, net, config),
        lambda s: make_expert(expert, expert_eps, s, task_obj),
        config,
        seed,
        agent_path,
        f"{helper} on {task_obj.name}/{split}",
    )
    rows = write_helper_replays(out, problem, split, chosen, play)
    ok = sum(r["success"] for r in rows)
    typer.echo(f"wrote {len(rows)} replays ({ok:.0f} successes) and {out}/index.html")


__all__ = ["replay"]
