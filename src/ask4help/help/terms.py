"""The help loop's terms: who acts (``AGENT``, ``EXPERT``), the episode metrics it reports, how the
agent's actions are drawn (agent noise and its per-episode seeds), how a loop runs
(:class:`LoopOptions`) and what the Ask4Help policy observes at each step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces

from ask4help.agents.base import FrozenAgent
from ask4help.config import HelpLoopConfig
from ask4help.errors import Ask4HelpError

AGENT, EXPERT = 0, 1
HELP_METRICS = (
    "success",
    "spl",
    "episode_length",
    "dist_to_target",
    "expert_proportion",
    "expert_actions",
    "asked_at_all",
    "longest_expert_span",
    "help_requests",
)
# what a person serving the agent bears, per episode: separate help requests (= help_requests), and
# whether the agent finished the job itself after the expert's last step (a successful hand-back)
BURDEN_METRICS = ("interruptions", "handback_success")
# how the agent's actions are drawn: "episode", common random numbers (every evaluation: each
# episode's draws are functions of its key and the step, ask4help.help.noise); "batch", one generator
# for all envs (training)
AGENT_NOISE = ("batch", "episode")


@dataclass(frozen=True)
class LoopOptions:
    """How a help loop runs, beside its rewards and :class:`HelpLoopConfig`: the task's
    ``obs_to_tensor`` (None: every key as a tensor), a ``fixed_reward_config`` (one for every
    episode, or one per ticket of the engine's deal: lanes; None: drawn per episode), whether infos
    break success and help down per configuration (``log_by_config``), the agent noise
    (:data:`AGENT_NOISE`), the ``device`` the frozen agent runs on, and whether to look its encoder
    features up per observation id (``feature_cache``, where the engine names its observations:
    :mod:`ask4help.agents.feature_cache`); under episode noise, the ``split`` and each ticket's
    ``episode_ids`` entry (:func:`ask4help.help.noise.episode_identity`) key the episodes' draws.
    The per-ticket options need an engine that plays a :class:`~ask4help.rl.deals.Deal`."""

    obs_to_tensor: Callable | None = None
    fixed_reward_config: int | tuple[int, ...] | None = None
    log_by_config: bool = True
    agent_noise: str = "batch"
    device: str | torch.device = "cpu"
    feature_cache: bool = False
    split: str = ""
    episode_ids: tuple[str, ...] | None = None  # per ticket
    step_limits: tuple[int | None, ...] | None = None  # per ticket (lanes): the loop's own step limit (None: none)
    noise_seeds: tuple[int, ...] | None = None  # per ticket (lanes): its episode key's seed (None: the reset seed)


def policy_observation_space(
    agent: FrozenAgent, num_configs: int, loop: HelpLoopConfig, success_prob: bool
) -> spaces.Dict:
    """What the Ask4Help policy reads at each step, for any help loop: the agent's beliefs, the last
    ask, whether the expert acted, the reward configuration, and the optional inputs the loop
    config turns on (success probability, the agent's proposed action, elapsed time, budget left)."""
    obs = {
        "beliefs": spaces.Box(-np.inf, np.inf, (agent.belief_size,), np.float32),
        "prev_ask": spaces.Discrete(2),
        "expert_acted": spaces.Discrete(2),
        "reward_config": spaces.Discrete(num_configs),
    }
    if success_prob:
        obs["success_prob"] = spaces.Box(0.0, 1.0, (1,), np.float32)
    if loop.action_obs:
        obs["agent_action"] = spaces.Discrete(agent.num_actions)
    if loop.progress_obs:
        obs["elapsed"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        if loop.budget is not None:
            obs["budget_left"] = spaces.Box(0.0, 1.0, (1,), np.float32)
    return spaces.Dict(obs)


def _default_obs_to_tensor(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Every observation key as a tensor; a key that is not numeric (a text mission, say) needs the
    task's own ``obs_to_tensor``."""
    out = {}
    for k, v in batch.items():
        try:
            out[k] = torch.as_tensor(v)
        except (TypeError, ValueError, RuntimeError):
            raise Ask4HelpError(
                f"observation {k!r} ({np.asarray(v).dtype}) cannot become a tensor: give the "
                "Task an obs_to_tensor that turns it into numbers"
            ) from None
    return out


__all__ = [
    "AGENT",
    "AGENT_NOISE",
    "BURDEN_METRICS",
    "EXPERT",
    "HELP_METRICS",
    "LoopOptions",
    "policy_observation_space",
]
