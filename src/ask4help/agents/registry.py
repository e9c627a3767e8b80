"""Loading a frozen agent: a checkpoint of a task's built-in agent, or an agent given as
``module:attribute``. The task is a resolved :class:`ask4help.Task` value (this layer imports no task)."""

from __future__ import annotations

from pathlib import Path

from ask4help.agents.base import freeze
from ask4help.checkpoint import load_checkpoint, observation_spec
from ask4help.config import from_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.refs import import_ref

AGENT_KIND = "agent"


def load_agent(path: str | Path, task, env):
    """Load a frozen agent: a checkpoint of ``task``'s built-in agent made for ``task`` and
    ``env``'s observation spec (or of a user's agent, recording its ``module:attribute`` as
    ``extra.agent_ref``: ``ask4help improve``'s), or ``module:attribute`` (a FrozenAgent or a function
    returning one)."""
    if ":" in str(path) and not Path(path).exists():
        return agent_from_ref(str(path))
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    state, meta = load_checkpoint(
        path, expect_kind=AGENT_KIND, expect_task=task.name, expect_observation_spec=observation_spec(space)
    )
    ref = (meta.get("extra") or {}).get("agent_ref")
    if ref:  # a user's agent fine-tuned by ask4help improve: its weights, loaded into what its reference builds
        return _load_into_ref(str(ref), state, path)
    cfg_cls = task.agent_config_class()
    cfg = from_dict(cfg_cls, meta.get("model_config") or {}, f"agent {path}", CheckpointError, "model_config")
    try:
        agent = task.new_agent(env, cfg)
        agent.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the built-in agent ({first})") from None
    return freeze(agent)


def _load_into_ref(ref: str, state, path):
    agent = agent_from_ref(ref)
    try:
        agent.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the agent {ref} builds ({first})") from None
    return freeze(agent)


def agent_from_ref(ref: str):
    """The frozen agent ``module:attribute`` names (a FrozenAgent, or a function returning one)."""
    from ask4help.agents.base import FrozenAgent

    obj = import_ref(ref, "--agent")
    if not isinstance(obj, FrozenAgent) and callable(obj) and not isinstance(obj, type):
        obj = obj()
    if not isinstance(obj, FrozenAgent):
        raise Ask4HelpError(
            f"--agent {ref!r} is a {type(obj).__name__}, not an ask4help FrozenAgent (or a function returning one)"
        )
    return freeze(obj)


__all__ = ["AGENT_KIND", "agent_from_ref", "load_agent"]
