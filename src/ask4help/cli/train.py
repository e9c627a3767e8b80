"""``ask4help train``: train an Ask4Help policy for a frozen agent on ``train-ask`` scenes.

Runs data-parallel under torchrun (DD-PPO; see ``ask4help.rl.distributed``)::

    torchrun --nproc-per-node 2 -m ask4help train --task objectnav --out runs/ask4help
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.train_agent import resolve_ppo_config
from ask4help.config import AskRewardConfig, HelpLoopConfig, HelpPolicyConfig
from ask4help.config import HELP_PPO as HELP_DEFAULTS
from ask4help.errors import Ask4HelpError, UnknownChoiceError

REWARD_MODES = ("graded", "paper", "single")


def _check_resumed_setup(run_dir: Path, setup) -> None:
    """A resumed run must keep the rewards, loop and policy it was started with: the flags are
    compared with its config.json (the reward default changed once, so this is not hypothetical)."""
    from ask4help.help.train import setup_from_meta

    try:
        saved = setup_from_meta(json.loads((run_dir / "config.json").read_text())["run"])
    except (OSError, ValueError, KeyError, TypeError):
        return  # resolve_ppo_config / trainer.resume report an unreadable run directory
    if saved == setup:
        return

    def rewards(r: AskRewardConfig) -> str:
        return f"fail costs {min(r.fail_costs):g}..{max(r.fail_costs):g}" + ("" if r.scale_by_fail_cost else ", unscaled")

    diffs = []
    if saved.rewards != setup.rewards:
        diffs.append(f"rewards ({rewards(saved.rewards)}, flags give {rewards(setup.rewards)})")
    diffs += [name for name in ("task", "loop", "policy") if getattr(saved, name) != getattr(setup, name)]
    raise Ask4HelpError(f"--resume {run_dir}: the run was started with another {'; '.join(diffs)}: "
                        f"pass the flags it was started with (its command is in config.json)")


def _rewards(grid: str, scale: bool | None) -> AskRewardConfig:
    rewards = {"graded": AskRewardConfig, "paper": AskRewardConfig.paper, "single": AskRewardConfig.single}[grid]()
    return rewards if scale is None else replace(rewards, scale_by_fail_cost=scale)


@app.command("train")
def train_cmd(
    task: str = typer.Option("objectnav", help="Task: objectnav or objectnav-tiny."),
    agent: Path = typer.Option(None, help="Frozen agent checkpoint [default: the shipped one]."),
    out: Path = typer.Option(None, help="Run directory: config.json, tb/, checkpoints/, model.safetensors."),
    reward_configs: str = typer.Option("graded", help="graded: r_fail = -(1 + m_i), m_i log-spaced 0.02..100, "
                                                      "30 configurations, one per episode; paper: r_fail = -(i+1), "
                                                      "i in 0..29; single: r_fail = -10."),
    scale_by_fail_cost: bool = typer.Option(None, help="Divide each episode's rewards by its configuration's fail "
                                                       "cost (same optimal policies, one return range) [default: on "
                                                       "for graded, off for paper and single]."),
    per_config_adv_norm: bool = typer.Option(False, help="Normalise PPO advantages per reward configuration "
                                                         "(each weighs the same in the gradient)."),
    steps: int = typer.Option(None, help=f"Total env steps over all ranks [default: {HELP_DEFAULTS.total_steps:,}]."),
    envs: int = typer.Option(None, help=f"Envs per rank [default: {HELP_DEFAULTS.num_envs}]."),
    seed: int = typer.Option(None, help=f"Seed [default: {HELP_DEFAULTS.seed}]."),
    budget: int = typer.Option(None, help="Train under a help budget: the expert acts at most K steps per episode."),
    success_predictor: Path = typer.Option(None, help="Feed this frozen success predictor's probability as an input."),
    time_inputs: bool = typer.Option(True, help="Feed the elapsed time (and, with --budget, the budget left)."),
    action_input: bool = typer.Option(True, help="Feed the action the agent proposes for this step."),
    init_from: Path = typer.Option(None, help="Start from this Ask4Help policy's weights (fine-tuning; same inputs)."),
    resume: Path = typer.Option(None, help="Continue a run directory exactly where it stopped."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Train the Ask4Help policy (DD-PPO under torchrun) on train-ask scenes; the agent stays frozen."""
    from ask4help.cli.common import load_agent_or_default
    from ask4help.help.success_predictor import load_success_predictor
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.rl.distributed import cleanup, init_distributed, make_trainer

    if reward_configs not in REWARD_MODES:
        raise UnknownChoiceError("--reward-configs", reward_configs, REWARD_MODES)
    if out is None and resume is None:
        raise Ask4HelpError("train needs --out DIR (or --resume DIR)")
    if init_from is not None and resume is not None:
        raise Ask4HelpError("--init-from starts a new run; --resume continues one: give one of them")
    if budget is not None and budget < 1:
        raise Ask4HelpError(f"--budget must be >= 1, got {budget}")
    out = out or resume
    ppo = resolve_ppo_config(resume, HELP_DEFAULTS, steps, envs, seed)
    if resume is None and per_config_adv_norm:
        ppo = replace(ppo, adv_norm_key="reward_config")
    frozen, agent_path = load_agent_or_default(task, agent)
    predictor = None
    if success_predictor is not None:
        predictor = load_success_predictor(success_predictor, task, frozen.belief_size)
    setup = HelpSetup(
        task=task,
        rewards=_rewards(reward_configs, scale_by_fail_cost),
        loop=HelpLoopConfig(budget=budget, progress_obs=time_inputs, action_obs=action_input),
        policy=replace(HelpPolicyConfig(), success_prob_repeat=48 if predictor is not None else 0),
    )
    if resume is not None:
        _check_resumed_setup(Path(resume), setup)
    command = "ask4help " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    ctx = init_distributed()
    try:
        trainer = help_policy_trainer(
            setup,
            frozen,
            ppo,
            Path(out),
            agent_path=agent_path,
            success_predictor=predictor,
            success_predictor_path=str(success_predictor or ""),
            command=command,
            trainer_factory=lambda *a, **k: make_trainer(ctx, *a, **k),
            init_from=init_from,
        )
        if resume is not None:
            trainer.resume(resume)
        stats = trainer.train(progress=progress and ctx.is_main)
        trainer.close()
    finally:
        cleanup()
    if os.environ.get("RANK", "0") == "0":
        typer.echo(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()
                               if not k.startswith("episode/config_")}))
