"""The state of a :class:`~ask4help.rl.ppo.PPOTrainer` as one value.

:class:`TrainerState` is everything that changes while the trainer trains (the model and the
optimizer aside): its :class:`RolloutState` (what the rollout side owns and carries from one
rollout to the next), the update counter, the update's own generator, the episode window and the
last stats. The trainer owns it (``trainer.state``), :mod:`ask4help.rl.trainer_state` saves and
loads it (the callbacks' own state included), and :mod:`ask4help.rl.overlap` ships the rollout part between processes
(:meth:`RolloutState.snapshot` / :meth:`RolloutState.restore`).
"""

from __future__ import annotations

import random
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ask4help.rl.autoreset import AutoresetAdapter
from ask4help.rl.logging import EpisodeWindow


class ResumeWarning(UserWarning):
    """A resume that works but is not what the user may assume (a skipped checkpoint, a
    continuation that is not exact). The CLI prints it as one ``warning:`` line."""


@dataclass(eq=False)
class RolloutState:
    """What the rollout side of a trainer owns: the envs (behind their autoreset adapter, which
    keeps the episode-start and pending-autoreset flags), the next observation, the recurrent
    state, the running episode return and length, the action generator and the frames counter."""

    adapter: AutoresetAdapter
    generator: torch.Generator  # actions (and, without overlap, the minibatch orders)
    device: torch.device
    next_obs: Any = None
    rnn: torch.Tensor | None = None  # (num_layers, num_envs, hidden)
    ep_return: np.ndarray | None = None
    ep_length: np.ndarray | None = None
    global_step: int = 0

    def new_episodes(self, obs: Any, rnn: torch.Tensor) -> None:
        """After the envs were reset to ``obs``: zero counters, recurrent state ``rnn``."""
        n = self.adapter.num_envs
        self.next_obs = obs
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.ep_length = np.zeros(n, dtype=np.int64)
        self.rnn = rnn.to(self.device)

    def snapshot(self) -> dict:
        """This state (the envs where they can say) and the global RNGs, as one picklable dict:
        what the overlapped rollout process sends back before a checkpoint."""
        can = self.adapter.can_save_state
        return {
            "env_states": self.adapter.get_state() if can else None,
            "episode_start": self.adapter.episode_start.copy(),
            "pending": self.adapter.pending.copy(),
            "next_obs": self.next_obs,
            "rnn_state": self.rnn.cpu(),
            "ep_return": self.ep_return.copy(),
            "ep_length": self.ep_length.copy(),
            "global_step": self.global_step,
            "rng_trainer": self.generator.get_state(),
            "rng_torch": torch.get_rng_state(),
            "rng_numpy": np.random.get_state(),
            "rng_python": random.getstate(),
        }

    def restore(self, s: Mapping) -> None:
        """Set what :meth:`snapshot` returned. Envs that cannot set their state keep theirs: their
        checkpoints resume with fresh episodes anyway (a warning says so)."""
        if s["env_states"] is not None and not self.adapter.set_state(
            s["env_states"], s["episode_start"], s["pending"]
        ):
            warnings.warn(
                "overlap: cannot restore the vector env's pending autoresets in the trainer; a checkpoint "
                "of it does not continue exactly",
                ResumeWarning,
                stacklevel=2,
            )
        self.next_obs, self.rnn = s["next_obs"], s["rnn_state"].to(self.device)
        self.ep_return, self.ep_length, self.global_step = s["ep_return"], s["ep_length"], s["global_step"]
        self.generator.set_state(s["rng_trainer"])
        torch.set_rng_state(s["rng_torch"])
        np.random.set_state(s["rng_numpy"])
        random.setstate(s["rng_python"])


@dataclass(eq=False)
class TrainerState:
    """The trainer's state: its rollout side plus the update's counters and records, why the run
    stopped early (``stop_reason``: set by a callback, :meth:`PPOTrainer.stop`), and the callbacks'
    own JSON-able state (``callbacks``: one entry per callback that keeps one, saved and resumed
    with the rest)."""

    rollout: RolloutState
    update_generator: torch.Generator  # the minibatch orders (the rollout's generator without overlap)
    window: EpisodeWindow
    update: int = 0
    last_stats: dict[str, float] = field(default_factory=dict)
    stop_reason: str | None = None
    callbacks: dict[str, Any] = field(default_factory=dict)

    @property
    def own_update_generator(self) -> bool:
        """Whether the update draws from a generator of its own (overlap) rather than the rollout's."""
        return self.update_generator is not self.rollout.generator


__all__ = ["ResumeWarning", "RolloutState", "TrainerState"]
