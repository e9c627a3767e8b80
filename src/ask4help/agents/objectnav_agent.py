"""The built-in ObjectNav agent (our EmbCLIP): view encoder + target embedding + GRU + heads.

* View encoder: one embedding per MiniGrid symbolic channel (object type, colour, state), summed
  into a (E, V, V) map; the target-category embedding is tiled over the map and concatenated (as
  EmbCLIP's goal encoder does), so the convolutions can match cells against the target locally;
  then two 3x3 convolutions and a linear layer.
* A target detector: one binary channel marking the cells whose (type, colour) equal the target
  category's, concatenated to the map. It stands in for EmbCLIP's image-goal similarity (CLIP
  features against the goal embedding) and made PPO learn the house task several times faster
  here (measured: without it, 8% success after 450k frames).
* A heading embedding, concatenated with the view features.
* A single-layer GRU; its hidden state is the agent's **beliefs** (what Ask4Help reads).
* Actor (logits over the 4 actions) and critic heads on the GRU output.

The previous action is **not** an input (as in EmbCLIP). The agent's history is its observation
sequence only, so a step taken by the expert reaches the agent exactly like one of its own: it
sees the resulting observation, and its GRU advances as on every step. Nothing in its inputs can
disagree with what was executed.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ask4help.agents.gru_actor_critic import GRUActorCritic
from ask4help.config import AgentConfig


class ObjectNavAgent(GRUActorCritic):
    def __init__(self, category_codes, num_actions: int = 4, view_size: int = 7, cfg: AgentConfig = AgentConfig()):
        """``category_codes``: the MiniGrid ``(object type, colour)`` indices of each target category, in
        the order of ``obs["target"]`` (the task gives them: ``ask4help.tasks.objectnav``)."""
        super().__init__()
        codes = torch.as_tensor(category_codes, dtype=torch.long).reshape(-1, 2)
        num_categories = int(codes.shape[0])
        self.build_minigrid_view(cfg, num_actions, view_size, cfg.cell_embed + cfg.target_embed + 1)
        # MiniGrid (type, colour) indices of every target category, for the target detector
        self.register_buffer("category_codes", codes, persistent=False)
        self.target_embed = nn.Embedding(num_categories, cfg.target_embed)
        self.direction_embed = nn.Embedding(4, cfg.direction_embed)
        self.build_core(cfg.feature_size + cfg.direction_embed, cfg.hidden_size, num_actions)

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features (N, F) from a flat batch of observations."""
        image = obs["image"].long()  # (N, V, V, 3)
        cells = sum(emb(image[..., i]) for i, emb in enumerate(self.cell_embeds))  # (N, V, V, E)
        target = self.target_embed(obs["target"].long())  # (N, G)
        tiled = target[:, None, None, :].expand(-1, image.shape[1], image.shape[2], -1)
        code = self.category_codes[obs["target"].long()]  # (N, 2)
        match = (image[..., :2] == code[:, None, None, :]).all(-1, keepdim=True).float()  # (N, V, V, 1)
        view = self.conv(torch.cat([cells, tiled, match], dim=-1).permute(0, 3, 1, 2)).flatten(1)
        view = F.relu(self.view_fc(view))
        direction = self.direction_embed(obs["direction"].long())
        return torch.cat([view, direction], dim=-1)


def build_objectnav_agent(env, cfg: AgentConfig, category_codes) -> ObjectNavAgent:
    """A fresh agent sized for ``env``'s observation and action spaces (``env`` may be a vector env);
    ``category_codes``: the task's ``(object type, colour)`` codes of its categories, the first
    ``observation_space["target"].n`` of which are used."""
    space = env.single_observation_space if hasattr(env, "single_observation_space") else env.observation_space
    actions = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    n = int(space["target"].n)
    return ObjectNavAgent(
        list(category_codes)[:n], num_actions=int(actions.n), view_size=space["image"].shape[0], cfg=cfg
    )
