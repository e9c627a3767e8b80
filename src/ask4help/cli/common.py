"""What several commands share: path flags, resolving the task, the frozen agent and the Ask4Help
policy to use, and (for the training commands) run directories and resume."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from ask4help.config import PPOConfig
from ask4help.errors import Ask4HelpError
from ask4help.tasks import Task, builtin_task_names, check_task, get_task, task_names

MAX_SEED = 2**31 - 1  # every seed flag: numpy, torch and gymnasium all accept 0..2**31 - 1
TASK_HELP = f"Task: {', '.join(task_names())}, or module:attribute (an ask4help.Task, or a function returning one)"
AGENT_HELP = (
    "Frozen agent: a checkpoint of the task's built-in agent, or module:attribute (a FrozenAgent, or a "
    "function returning one)"
)
ENGINE_HELP = (
    "The help loop: batched (the task's batched engine), reference (its envs one by one) or auto "
    "(batched where the task has one, the expert is its own and the episodes are the split's fixed "
    "ones); the numbers are the same on either, batched is faster. cached: batched with the agent's "
    "encoder features looked up per observation (objectnav, objectnav3d), for tasks whose encoder is "
    "the cost: the same numbers but where float rounding flips a rare sample."
)


_CHECKED: set[str] = set()


def confidence_option():
    """The ``--confidence`` option of the commands that deploy by target."""
    import typer

    return typer.Option(
        None,
        min=0.5,
        max=0.999,
        help="Confidence of the bound for --target-success [default: 0.9] and --max-help [default: none, the "
        "point estimate].",
    )


def resolve_task(ref: str | Task) -> Task:
    """The task a command runs, resolved once at the edge: a registered name or ``module:attribute``.
    A task that is not built in (a user's) is run once per process through
    :func:`ask4help.tasks.check_task` first, so a broken contract is one line before any work starts
    (the built-in tasks are checked by the test suite)."""
    task = get_task(ref)
    if task.name not in _CHECKED:
        if task.name not in builtin_task_names():
            check_task(task)
        _CHECKED.add(task.name)
    return task


def path_arg(value) -> Path:
    """The parser of every path flag: ``''`` is refused (click would turn it into ``.``, the
    current directory, and a run or a sweep would silently write there)."""
    import typer

    if isinstance(value, Path):
        return value
    if not str(value).strip():
        raise typer.BadParameter("is empty; expected a path")
    return Path(value)


# --------------------------------------------------------------------------- training runs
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
    import dataclasses

    changes = {
        k: v
        for k, v in (
            ("total_steps", steps),
            ("num_envs", envs),
            ("seed", seed),
            ("checkpoint_every", checkpoint_every),
        )
        if v is not None
    }
    return dataclasses.replace(defaults, **changes)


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
