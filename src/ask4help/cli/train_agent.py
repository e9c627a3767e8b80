"""``ask4help train-agent``: train the built-in frozen agent with PPO on ``train-agent`` scenes.

A resumed run (``--resume DIR``) takes everything from the run's config.json (task, PPO config,
model config); a flag given with it must agree with the run or is refused.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import MAX_SEED, path_arg
from ask4help.config import AGENT_PPO as AGENT_DEFAULTS, PPOConfig
from ask4help.errors import Ask4HelpError


def run_directory(out: Path | None, resume: Path | None, overwrite: bool, command: str) -> Path:
    """The run directory of a training command: ``--out`` for a new run, ``--resume`` for a
    continued one (both, only when they agree)."""
    if out is None and resume is None:
        raise Ask4HelpError(f"{command} needs --out DIR (or --resume DIR)")
    if resume is not None and overwrite:
        raise Ask4HelpError("--overwrite replaces a run; --resume continues one: give one of them")
    if out is not None and resume is not None and Path(out).resolve() != Path(resume).resolve():
        raise Ask4HelpError(f"--out {out} and --resume {resume} name different directories; a resumed run "
                            "continues in its own directory")
    return Path(resume if resume is not None else out)


def lock_run_directory(path: Path, resume: bool, overwrite: bool):
    """The run directory's lock (only rank 0 of a torchrun job takes it), held until exit."""
    from ask4help.outputs import RunDirectory

    if os.environ.get("RANK", "0") != "0":
        return None
    return RunDirectory(path, resume=resume, overwrite=overwrite, flag="--resume" if resume else "--out")


def resolve_ppo_config(
    resume: Path | None, defaults: PPOConfig, steps: int | None, envs: int | None, seed: int | None,
    checkpoint_every: int | None = None,
) -> PPOConfig:
    """The run's PPO config: the saved one when resuming (flags must agree; only
    ``--checkpoint-every`` may change), else flags on defaults."""
    import dataclasses

    from ask4help.rl.ppo import read_run_config

    if resume is None:
        changes = {k: v for k, v in (("total_steps", steps), ("num_envs", envs), ("seed", seed),
                                     ("checkpoint_every", checkpoint_every)) if v is not None}
        return dataclasses.replace(defaults, **changes)
    saved, _ = read_run_config(resume)
    for name, flag, value in (("total_steps", "--steps", steps), ("num_envs", "--envs", envs), ("seed", "--seed", seed)):
        if value is not None and getattr(saved, name) != value:
            raise Ask4HelpError(f"{flag} {value} differs from the resumed run's {getattr(saved, name)}")
    if checkpoint_every is not None:
        saved = dataclasses.replace(saved, checkpoint_every=checkpoint_every)
    return saved


def resumed_task(resume: Path | None, task: str | None, default: str = "objectnav") -> str:
    """The task of the run: the resumed run's own (``--task`` must agree), else the flag."""
    if resume is None:
        return task or default
    from ask4help.rl.ppo import read_run_config

    from ask4help.tasks import get_task

    _, run = read_run_config(resume)
    ref = (run.get("extra") or {}).get("task_ref") or run["task"]  # module:attribute for a user's task
    if task is not None and task not in (ref, run["task"]) and get_task(task).name != run["task"]:
        raise Ask4HelpError(f"--task {task} differs from the resumed run's task {run['task']!r}")
    return ref


def command_line() -> str:
    return "ask4help " + " ".join(shlex.quote(a) for a in sys.argv[1:])


@app.command("train-agent")
def train_agent_cmd(
    task: str = typer.Option(None, help="Task: objectnav or objectnav-tiny [default: objectnav; with --resume, "
                                        "the run's]."),
    out: Path = typer.Option(None, parser=path_arg, help="Run directory: config.json, tb/ logs, checkpoints/, model.safetensors. "
                                        "Must be empty or new (see --overwrite)."),
    steps: int = typer.Option(None, min=1, help=f"Total env steps [default: {AGENT_DEFAULTS.total_steps:,}]."),
    envs: int = typer.Option(None, min=1, max=4096, help=f"Parallel envs [default: {AGENT_DEFAULTS.num_envs}]."),
    seed: int = typer.Option(None, min=0, max=MAX_SEED, help=f"Seed [default: {AGENT_DEFAULTS.seed}]."),
    checkpoint_every: int = typer.Option(None, min=0, help="Write a resumable checkpoint every N env steps; 0: only "
                                                           f"at the end [default: {AGENT_DEFAULTS.checkpoint_every:,}]."),
    resume: Path = typer.Option(None, parser=path_arg, help="Continue this run directory exactly where it stopped (everything "
                                           "comes from its config.json)."),
    overwrite: bool = typer.Option(False, help="Replace the run in a non-empty --out (its config, model, "
                                               "checkpoints and logs are deleted)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Train the built-in agent (view CNN + GRU actor-critic) with recurrent PPO on train-agent scenes."""
    from ask4help.agents.train import train_agent
    from ask4help.config import AgentConfig, from_dict
    from ask4help.tasks import get_task
    from ask4help.rl.ppo import read_run_config

    run_dir = run_directory(out, resume, overwrite, "train-agent")
    task = resumed_task(resume, task)
    get_task(task)  # validates the task (a name or module:attribute, recorded as given)
    ppo = resolve_ppo_config(resume, AGENT_DEFAULTS, steps, envs, seed, checkpoint_every)
    agent_cfg, command = AgentConfig(), command_line()
    if resume is not None:  # the run's own model config and command
        _, run = read_run_config(resume)
        agent_cfg = from_dict(AgentConfig, run.get("model_config") or {}, f"--resume {resume}: config.json", field="run.model_config")
        command = run.get("command") or command
    lock = lock_run_directory(run_dir, resume is not None, overwrite)
    try:
        stats = train_agent(task, run_dir, ppo, resume=resume, progress=progress, command=command,
                            agent_cfg=agent_cfg)
    finally:
        if lock is not None:
            lock.release()
    if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
        typer.echo(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}))
