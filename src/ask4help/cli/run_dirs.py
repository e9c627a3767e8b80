"""The training commands' run directories (``train``, ``train-agent``): their shared flags,
checking and locking ``--out``, a new run's PPO config from the flags, continuing a saved run
(``--resume``), and the command line a run records."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from ask4help.cli.common import path_option, resolve_task, task_option, with_flags
from ask4help.config import PPOConfig
from ask4help.errors import Ask4HelpError


def run_task_option():
    """``--task`` of a command that runs in a run directory (``train``, ``train-agent``, ``improve``)."""
    return task_option(" [default: objectnav; with --resume, the run's].", default=None)


def steps_option(suffix: str):
    """``--steps``: "Total env steps", then the command's ``suffix`` (its default)."""
    import typer

    return typer.Option(None, min=1, help="Total env steps" + suffix)


def checkpoint_every_option(default: str):
    """``--checkpoint-every``: the checkpoint period, the ``default`` the command's help names."""
    import typer

    return typer.Option(
        None,
        min=0,
        help=f"Write a resumable checkpoint every N env steps; 0: only at the end [default: {default}].",
    )


def overlap_option(help: str):
    """``--overlap/--no-overlap``: collect the next rollout while the update trains on this one."""
    import typer

    return typer.Option(None, help=help)


def init_from_option(what: str):
    """``--init-from``: "Start from this ", then ``what`` the command starts a new run from."""
    return path_option("Start from this " + what)


def out_option():
    """``--out``: the run directory of a training command."""
    return path_option(
        "Run directory: config.json, tb/ logs, checkpoints/, model.safetensors. Must be empty or new (see "
        "--overwrite)."
    )


def resume_option():
    """``--resume``: the run directory a training command continues."""
    return path_option("Continue this run directory exactly where it stopped (everything comes from its config.json).")


def overwrite_option():
    """``--overwrite``: replace a non-empty ``--out``."""
    import typer

    return typer.Option(
        False, help="Replace the run in a non-empty --out (its config, model, checkpoints and logs are deleted)."
    )


def run_directory(out: Path | None, resume: Path | None, overwrite: bool, command: str) -> Path:
    """The run directory of a training command: ``--out`` for a new run, ``--resume`` for a
    continued one (both, only when they agree)."""
    if out is None and resume is None:
        raise Ask4HelpError(f"{command} needs --out DIR (or --resume DIR)")
    if resume is not None and overwrite:
        raise Ask4HelpError("--overwrite replaces a run; --resume continues one: give one of them")
    if out is not None and resume is not None and Path(out).resolve() != Path(resume).resolve():
        raise Ask4HelpError(
            f"--out {out} and --resume {resume} name different directories; a resumed run "
            "continues in its own directory"
        )
    return Path(resume if resume is not None else out)


def lock_run_directory(path: Path, resume: bool, overwrite: bool):
    """The run directory's lock (only rank 0 of a torchrun job takes it), held until exit."""
    from ask4help.outputs import RunDirectory

    if os.environ.get("RANK", "0") != "0":
        return None
    return RunDirectory(path, resume=resume, overwrite=overwrite, flag="--resume" if resume else "--out")


def new_ppo_config(
    defaults: PPOConfig, steps: int | None, envs: int | None, seed: int | None, checkpoint_every: int | None
) -> PPOConfig:
    """A new run's PPO config: the flags given, on the defaults."""
    return with_flags(defaults, total_steps=steps, num_envs=envs, seed=seed, checkpoint_every=checkpoint_every)


def resumed_run(
    resume: Path,
    kind: type,
    task: str | None,
    steps: int | None,
    envs: int | None,
    seed: int | None,
    checkpoint_every: int | None,
    given: dict | None = None,
):
    """``(run, metadata)`` of the run ``--resume`` continues; every flag given must say what the
    run is (``given``: the command's own flags, see :func:`ask4help.runs.refuse_differing`), only
    ``--checkpoint-every`` may change."""
    from ask4help.rl.run_dir import read_run
    from ask4help.runs import refuse_differing, with_checkpoint_every

    run, meta = read_run(resume)
    if not isinstance(run, kind):
        raise Ask4HelpError(f"--resume {resume} is a {type(run).__name__} directory, not a {kind.__name__} one")
    flags = dict(given or {})
    if task is not None:  # a name and a module:attribute for the same task agree
        flags["--task"] = ("task", task, run.task if resolve_task(task).name == resolve_task(run.task).name else task)
    for flag, name, value in (
        ("--steps", "total_steps", steps),
        ("--envs", "num_envs", envs),
        ("--seed", "seed", seed),
    ):
        if value is not None:
            flags[flag] = (f"ppo.{name}", value, value)
    refuse_differing(resume, run, flags)
    return with_checkpoint_every(run, checkpoint_every), meta


def command_line() -> str:
    return "ask4help " + " ".join(shlex.quote(a) for a in sys.argv[1:])


__all__ = [
    "checkpoint_every_option",
    "command_line",
    "init_from_option",
    "lock_run_directory",
    "new_ppo_config",
    "out_option",
    "overlap_option",
    "overwrite_option",
    "resume_option",
    "resumed_run",
    "run_directory",
    "run_task_option",
    "steps_option",
]
