"""What several commands share: resolving the frozen agent and the Ask4Help policy to use."""

from __future__ import annotations

from pathlib import Path

from ask4help.agents.base import freeze
from ask4help.agents.registry import default_agent_path, load_agent
from ask4help.errors import Ask4HelpError
from ask4help.shipped import record_path, shipped_checkpoint
from ask4help.tasks import Task, get_task

MAX_SEED = 2**31 - 1  # every seed flag: numpy, torch and gymnasium all accept 0..2**31 - 1


def path_arg(value) -> Path:
    """The parser of every path flag: ``''`` is refused (click would turn it into ``.``, the
    current directory, and a run or a sweep would silently write there)."""
    import typer

    if isinstance(value, Path):
        return value
    if not str(value).strip():
        raise typer.BadParameter("is empty; expected a path")
    return Path(value)


def default_policy_path(task: str | Task) -> Path | None:
    """The task's shipped Ask4Help policy (None when it ships none)."""
    name = get_task(task).shipped.get("policy")
    return shipped_checkpoint(name) if name else None


def load_agent_or_default(task: str | Task, path: Path | None, allow_random: bool = False):
    """``(frozen agent, path used as recorded in metadata)``: ``path`` is a checkpoint of the task's
    built-in agent or ``module:attribute``; the shipped agent when None. With ``allow_random`` (the
    expert-only helper never executes the agent's actions) a missing shipped agent falls back to an
    untrained one."""
    task = get_task(task)
    env = task.env("val")
    if path is None:
        path = default_agent_path(task)
        if path is None or not path.exists():
            if allow_random and task.build_agent is not None:
                return freeze(task.new_agent(env)), "untrained"
            raise Ask4HelpError(f"no shipped agent for task {task.name!r}; pass --agent PATH (see ask4help "
                                "train-agent) or --agent module:attribute")
    return load_agent(path, task, env), record_path(path)


def load_policy_or_default(task: str | Task, path: Path | None, agent, success_predictor=None):
    from ask4help.help.loading import load_help_policy

    task = get_task(task)
    if path is None:
        path = default_policy_path(task)
        if path is None or not path.exists():
            raise Ask4HelpError(f"no shipped Ask4Help policy for task {task.name!r}; pass --policy PATH "
                                "(see ask4help train)")
    return load_help_policy(path, task.name, agent, success_predictor)
