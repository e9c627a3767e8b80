"""What every built-in agent shares: a GRU over per-step features, an actor and a critic.

A built-in agent (``objectnav_agent``, ``rearrangement_agent``) only says how it turns one
observation into features (``encode``); this base class gives it the recurrent core (orthogonal
GRU weights, a small-gain actor) and both interfaces: ``forward`` for PPO over ``(T, B)``
sequences, and ``step`` as a :class:`~ask4help.agents.base.FrozenAgent` whose beliefs are the
GRU's output.
"""

from __future__ import annotations

import torch
from torch import nn

from ask4help.agents.base import AgentStep, FrozenAgent
from ask4help.rl.recurrent import masked_gru

MINIGRID_CHANNELS = (11, 6, 3)  # MiniGrid symbolic encoding ranges: 11 object types, 6 colours, 3 states


class GRUActorCritic(FrozenAgent):
    """Subclasses set ``self.cfg`` (an ``AgentConfig``), build their encoder, call
    :meth:`build_core` and implement ``encode(obs) -> (N, F)``."""

    def build_core(self, feature_size: int, hidden_size: int, num_actions: int) -> None:
        self.gru = nn.GRU(feature_size, hidden_size)
        self.actor = nn.Linear(hidden_size, num_actions)
        self.critic = nn.Linear(hidden_size, 1)
        for name, p in self.gru.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)

    def build_minigrid_view(self, cfg, num_actions: int, view_size: int, conv_in: int) -> None:
        """The encoder of a MiniGrid view (the built-in 2D agents): an embedding per symbolic channel
        (object type, colour, state), a two-layer conv over ``conv_in`` channels and a linear layer to
        ``cfg.feature_size``, built in this order (the order draws the initial weights)."""
        self.cfg, self.num_actions, self.belief_size = cfg, num_actions, cfg.hidden_size
        self.cell_embeds = nn.ModuleList(nn.Embedding(n, cfg.cell_embed) for n in MINIGRID_CHANNELS)
        c1, c2 = cfg.conv_channels
        self.conv = nn.Sequential(nn.Conv2d(conv_in, c1, 3, padding=1), nn.ReLU(), nn.Conv2d(c1, c2, 3), nn.ReLU())
        self.view_fc = nn.Linear(c2 * (view_size - 2) ** 2, cfg.feature_size)

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(1, batch_size, self.gru.hidden_size, device=self.actor.weight.device)

    def forward(self, obs, state, episode_start):
        """PPO interface: obs values (T, B, ...) -> logits (T, B, A), values (T, B), new state."""
        T, B = episode_start.shape
        flat = {k: v.reshape(T * B, *v.shape[2:]) for k, v in obs.items()}
        x = self.encode(flat).view(T, B, -1)
        out, new_state = masked_gru(self.gru, x, state, episode_start)
        return self.actor(out), self.critic(out).squeeze(-1), new_state

    def step(self, obs, state, episode_start) -> AgentStep:
        """Frozen-agent interface: one step for a batch (B, ...)."""
        return self.step_features(self.encode(obs), state, episode_start)

    def step_features(self, features, state, episode_start) -> AgentStep:
        """:meth:`step` from the encoder's features (B, F) (:mod:`ask4help.agents.feature_cache`)."""
        out, new_state = masked_gru(self.gru, features.unsqueeze(0), state, episode_start.view(1, -1))
        return AgentStep(logits=self.actor(out[0]), state=new_state, beliefs=out[0])


__all__ = ["GRUActorCritic"]
