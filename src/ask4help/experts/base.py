"""The one small interface every expert implements.

An expert answers "which action now?" for the *current* state of an env, from any state, at any
time (the help loop asks it mid-episode, after the agent has wandered). Each call is one query:
with a human expert, queries are the cost Ask4Help minimises, so callers only ask on the steps
where the expert acts. Experts that use randomness draw it from their own seeded generator.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import gymnasium as gym


class Expert(ABC):
    name: str = "expert"

    @abstractmethod
    def act(self, env: gym.Env) -> int:
        """The expert's action for ``env``'s current state (``env`` may be wrapped)."""

    def seed(self, seed: int | None) -> None:  # noqa: B027 - optional hook for stochastic experts
        """Re-seed the expert's own randomness (deterministic experts ignore it)."""
