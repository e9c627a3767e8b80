"""The built-in rearrangement agent: both egocentric views + heading + held object -> GRU -> heads.

* View encoder: the current and the goal view, each cell embedded per MiniGrid channel (type,
  colour, state; the embeddings shared by the two views), concatenated with one binary channel
  marking the cells where the two views differ (what the 1-phase agent must fix: it reads nothing
  but its observations), then two 3x3 convolutions and a linear layer.
* Heading and held-object embeddings (``AgentConfig.direction_embed`` / ``target_embed``),
  concatenated with the view features.
* A single-layer GRU whose hidden state is the agent's **beliefs** (what Ask4Help reads), and
  actor / critic heads, as in the ObjectNav agent (``objectnav_agent.py``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ask4help.agents.gru_actor_critic import GRUActorCritic
from ask4help.config import AgentConfig


class RearrangementAgent(GRUActorCritic):
    def __init__(self, num_held: int, num_actions: int = 7, view_size: int = 7, cfg: AgentConfig = AgentConfig()):
        super().__init__()
        self.build_minigrid_view(cfg, num_actions, view_size, 2 * cfg.cell_embed + 1)
        self.held_embed = nn.Embedding(num_held, cfg.target_embed)
        self.direction_embed = nn.Embedding(4, cfg.direction_embed)
        self.build_core(cfg.feature_size + cfg.direction_embed + cfg.target_embed, cfg.hidden_size, num_actions)

    def _cells(self, image: torch.Tensor) -> torch.Tensor:
        image = image.long().clamp(min=0)
        return sum(emb(image[..., i].clamp(max=emb.num_embeddings - 1)) for i, emb in enumerate(self.cell_embeds))

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features (N, F) from a flat batch of observations."""
        now, goal = obs["image"], obs["goal_image"]
        differs = (now != goal).any(-1, keepdim=True).float()
        x = torch.cat([self._cells(now), self._cells(goal), differs], dim=-1).permute(0, 3, 1, 2)
        view = F.relu(self.view_fc(self.conv(x).flatten(1)))
        return torch.cat(
            [view, self.direction_embed(obs["direction"].long()), self.held_embed(obs["held"].long())], -1
        )


def build_rearrangement_agent(env, cfg: AgentConfig = AgentConfig()) -> RearrangementAgent:
    """A fresh agent sized for ``env``'s observation and action spaces."""
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    actions = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    return RearrangementAgent(
        num_held=int(space["held"].n), num_actions=int(actions.n), view_size=space["image"].shape[0], cfg=cfg
    )
