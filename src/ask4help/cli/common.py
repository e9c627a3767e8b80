"""What several commands share: resolving the frozen agent and the Ask4Help policy to use."""

from __future__ import annotations

from pathlib import Path

from ask4help.agents.base import freeze
from ask4help.agents.registry import build_agent, default_agent_path, load_agent
from ask4help.envs import make_task_env
from ask4help.errors import Ask4HelpError
from ask4help.shipped import record_path, shipped_checkpoint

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


def default_policy_path(task: str) -> Path:
    return shipped_checkpoint(f"ask4help_{task}.safetensors")


def load_agent_or_default(task: str, path: Path | None, allow_random: bool = False):
    """``(frozen agent, path used as recorded in metadata)``; the shipped agent when ``path`` is None. With
    ``allow_random`` (the expert-only helper never executes the agent's actions) a missing
    shipped agent falls back to an untrained one."""
    env = make_task_env(task, "val")
    if path is None:
        path = default_agent_path(task)
        if not path.exists():
            if allow_random:
                return freeze(build_agent(env)), "untrained"
            raise Ask4HelpError(f"no shipped agent for task {task!r}; pass --agent PATH (see ask4help train-agent)")
    return load_agent(path, task, env), record_path(path)


def load_policy_or_default(task: str, path: Path | None, agent, success_predictor=None):
    from ask4help.help.loading import load_help_policy

    if path is None:
        path = default_policy_path(task)
        if not path.exists():
            raise Ask4HelpError(f"no shipped Ask4Help policy for task {task!r}; pass --policy PATH (see ask4help train)")
    return load_help_policy(path, task, agent, success_predictor)
