"""``ask4help train-agent``: train the built-in frozen agent with PPO on ``train-agent`` scenes."""

from __future__ import annotations

import json
import os
import shlex
import sys
from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.config import AGENT_PPO as AGENT_DEFAULTS, PPOConfig
from ask4help.errors import Ask4HelpError



def resolve_ppo_config(
    resume: Path | None, defaults: PPOConfig, steps: int | None, envs: int | None, seed: int | None
) -> PPOConfig:
    """The run's PPO config: the saved one when resuming (flags must agree), else flags on defaults."""
    import dataclasses

    if resume is None:
        changes = {k: v for k, v in (("total_steps", steps), ("num_envs", envs), ("seed", seed)) if v is not None}
        return dataclasses.replace(defaults, **changes)
    cfg_file = Path(resume) / "config.json"
    if not cfg_file.exists():
        raise Ask4HelpError(f"--resume {resume}: not a run directory (no config.json)")
    try:
        saved = PPOConfig(**json.loads(cfg_file.read_text())["ppo"])
    except (ValueError, KeyError, TypeError) as e:
        raise Ask4HelpError(f"--resume {resume}: unreadable config.json ({e})") from None
    for name, flag, value in (("total_steps", "--steps", steps), ("num_envs", "--envs", envs), ("seed", "--seed", seed)):
        if value is not None and getattr(saved, name) != value:
            raise Ask4HelpError(f"{flag} {value} differs from the resumed run's {getattr(saved, name)}")
    return saved


@app.command("train-agent")
def train_agent_cmd(
    task: str = typer.Option("objectnav", help="Task: objectnav or objectnav-tiny."),
    out: Path = typer.Option(None, help="Run directory: config.json, tb/ logs, checkpoints/, model.safetensors."),
    steps: int = typer.Option(None, help=f"Total env steps [default: {AGENT_DEFAULTS.total_steps:,}]."),
    envs: int = typer.Option(None, help=f"Parallel envs [default: {AGENT_DEFAULTS.num_envs}]."),
    seed: int = typer.Option(None, help=f"Seed [default: {AGENT_DEFAULTS.seed}]."),
    resume: Path = typer.Option(None, help="Continue a run directory exactly where it stopped."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Train the built-in agent (view CNN + GRU actor-critic) with recurrent PPO on train-agent scenes."""
    from ask4help.agents.train import train_agent

    if out is None and resume is None:
        raise Ask4HelpError("train-agent needs --out DIR (or --resume DIR)")
    out = out or resume
    ppo = resolve_ppo_config(resume, AGENT_DEFAULTS, steps, envs, seed)
    command = "ask4help " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    stats = train_agent(task, Path(out), ppo, resume=resume, progress=progress, command=command)
    if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
            typer.echo(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}))
