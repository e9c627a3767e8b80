"""``ask4help replay``: watch a helper's episodes as GIFs (the expert's steps framed red)."""

from __future__ import annotations

from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_option,
    confidence_option,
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
    path_option,
    policy_option,
    resolve_task,
    reward_config_option,
    seed_option,
    split_option,
    success_predictor_option,
    target_success_option,
    task_option,
)
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.help.loading import load_agent_or_default


@app.command("replay")
def replay(
    task: str = task_option(),
    split: str = split_option("Split."),
    helper: str = helper_option("ask4help"),
    agent: Path = agent_option(),
    policy: Path = policy_option(),
    success_predictor: Path = success_predictor_option(),
    reward_config: int = reward_config_option("Ask4Help reward configuration i."),
    max_help: float = max_help_option(),
    max_help_rule: str = max_help_rule_option(),
    target_success: float = target_success_option(),
    confidence: float = confidence_option(),
    p: float = p_option(),
    eps: float = eps_option(),
    m: int = m_option(),
    n: int = n_option(),
    expert: str = expert_option(),
    expert_eps: float = expert_eps_option(),
    episodes: int = episodes_option("Episodes (spread over the split's scenes).", 5, max=1000),
    seed: int = seed_option("Episode k is played with seed SEED + k."),
    out: Path = path_option("Output directory (GIFs, index.html, replays.json).", ...),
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
