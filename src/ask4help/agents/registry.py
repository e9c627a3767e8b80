"""Building, saving and loading the built-in agent, and the shipped checkpoints."""

from __future__ import annotations

from pathlib import Path

from ask4help.agents.base import freeze
from ask4help.agents.objectnav_agent import ObjectNavAgent
from ask4help.checkpoint import load_checkpoint, observation_spec
from ask4help.config import AgentConfig, from_dict
from ask4help.errors import CheckpointError
from ask4help.shipped import shipped_checkpoint

AGENT_KIND = "agent"


def default_agent_path(task: str) -> Path:
    return shipped_checkpoint(f"agent_{task}.safetensors")


def build_agent(env, cfg: AgentConfig = AgentConfig()) -> ObjectNavAgent:
    """A fresh built-in agent sized for ``env``'s observation and action spaces."""
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    actions = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    return ObjectNavAgent(
        num_categories=int(space["target"].n), num_actions=int(actions.n), view_size=space["image"].shape[0], cfg=cfg
    )


def load_agent(path: str | Path, task: str, env) -> ObjectNavAgent:
    """Load a frozen agent checkpoint made for ``task`` and ``env``'s observation spec."""
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    state, meta = load_checkpoint(
        path, expect_kind=AGENT_KIND, expect_task=task, expect_observation_spec=observation_spec(space)
    )
    cfg = from_dict(AgentConfig, meta.get("model_config") or {}, f"agent {path}", CheckpointError, "model_config")
    try:
        agent = build_agent(env, cfg)
        agent.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the built-in agent ({first})") from None
    return freeze(agent)


__all__ = ["AGENT_KIND", "build_agent", "default_agent_path", "load_agent", "shipped_checkpoint"]
