"""The interface every frozen agent implements, and the freezing rule.

Ask4Help needs nothing of an agent but this: given a batch of observations, its recurrent state
and episode-start flags, return its action logits, its new recurrent state and its *beliefs*
(the recurrent hidden state that the Ask4Help policy reads). Wrap your own torch model in a thin
adapter (see docs/tutorial.md) and every helper, the help loop and Ask4Help training work with it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class AgentStep:
    """What a frozen agent returns for one step of a batch.

    Attributes:
        logits: (B, A) action logits.
        state: the new recurrent state (agent-defined shape, batch on dim 1).
        beliefs: (B, belief_size), the input the Ask4Help policy reads.
    """

    logits: torch.Tensor  # (B, A) action logits
    state: torch.Tensor  # the new recurrent state, agent-defined shape with batch on dim 1
    beliefs: torch.Tensor  # (B, belief_size), the input Ask4Help reads


class FrozenAgent(nn.Module, ABC):
    """A pretrained recurrent agent that Ask4Help reads and never trains.

    Attributes:
        num_actions: the size of its discrete action space (checked against the env's).
        belief_size: the width of the beliefs its ``step`` returns.
    """

    num_actions: int
    belief_size: int

    @abstractmethod
    def initial_state(self, batch_size: int) -> torch.Tensor:
        """Recurrent state for a batch at episode start (batch on dim 1)."""

    @abstractmethod
    def step(self, obs: dict[str, torch.Tensor], state: torch.Tensor, episode_start: torch.Tensor) -> AgentStep:
        """One step for a batch: ``obs`` values are (B, ...); the state is reset where
        ``episode_start`` (B,) is true before the step is processed."""


def freeze(agent: nn.Module) -> nn.Module:
    """Eval mode and no gradients: a frozen agent is never trained and never in an optimizer."""
    agent.eval()
    agent.requires_grad_(False)
    return agent


def weights_checksum(module: nn.Module) -> str:
    """SHA-256 over every parameter and buffer, to prove weights did not change."""
    import hashlib

    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()
