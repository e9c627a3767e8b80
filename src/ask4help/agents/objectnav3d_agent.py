"""The built-in 3D ObjectNav agent: a CNN over the RGB frame + a target embedding -> GRU -> heads.

* Frame encoder: the (H, W, 3) uint8 frame scaled to [0, 1], three convolutions (8x8 stride 4,
  4x4 stride 2, 3x3 stride 1, the Nature-DQN shape at ``AgentConfig.conv_channels`` widths, ReLU)
  and a linear layer to ``feature_size``.
* The target category's embedding (``target_embed``), concatenated with the frame features.
* A single-layer GRU whose hidden state is the agent's **beliefs** (what Ask4Help reads), and actor /
  critic heads (``gru_actor_critic.GRUActorCritic``, shared with the other built-in agents).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ask4help.agents.gru_actor_critic import GRUActorCritic
from ask4help.config import AgentConfig


class ObjectNav3DAgent(GRUActorCritic):
    def __init__(
        self, num_categories: int, frame_shape: tuple[int, int], num_actions: int = 4, cfg: AgentConfig = AgentConfig()
    ):
        super().__init__()
        self.cfg = cfg
        self.num_actions = num_actions
        self.belief_size = cfg.hidden_size
        c1, c2 = cfg.conv_channels
        self.conv = nn.Sequential(
            nn.Conv2d(3, c1, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(c2, c2, 3),
            nn.ReLU(),
        )
        with torch.no_grad():
            conv_out = self.conv(torch.zeros(1, 3, *frame_shape)).numel()
        self.frame_fc = nn.Linear(conv_out, cfg.feature_size)
        self.target_embed = nn.Embedding(num_categories, cfg.target_embed)
        self.build_core(cfg.feature_size + cfg.target_embed, cfg.hidden_size, num_actions)

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features (N, F) from a flat batch of observations."""
        frame = obs["rgb"].float().permute(0, 3, 1, 2) / 255.0  # (N, 3, H, W)
        x = F.relu(self.frame_fc(self.conv(frame).flatten(1)))
        return torch.cat([x, self.target_embed(obs["target"].long())], dim=-1)


def build_objectnav3d_agent(env, cfg: AgentConfig = AgentConfig()) -> ObjectNav3DAgent:
    """A fresh agent sized for ``env``'s observation and action spaces."""
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    actions = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    h, w = space["rgb"].shape[:2]
    return ObjectNav3DAgent(
        num_categories=int(space["target"].n), frame_shape=(h, w), num_actions=int(actions.n), cfg=cfg
    )
