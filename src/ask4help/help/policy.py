"""The Ask4Help policy: embeddings of the help history and the user's preference, an MLP, a GRU
and an actor over {agent, expert} with a critic (paper Fig. 2; official sizes).

Inputs (all from :class:`ask4help.help.loop.HelpVectorEnv` observations): the frozen agent's
beliefs (already detached: they come out of the frozen agent under ``no_grad``), an embedding of
the previous help decision, an embedding of whether the expert acted at the previous step, the
reward-configuration embedding (12-d), optionally the success predictor's probability
(repeated ``success_prob_repeat`` times, 48 in the official code), and, when the loop observes
them (not in the official code: see ``HelpLoopConfig.progress_obs`` and ``action_obs``), an
embedding of the action the agent proposes for this step and a Linear + ReLU embedding of the
elapsed time and the help budget left. Which inputs a policy reads is fixed when it is built, so
extra observation keys (say, a budget it was not trained with) are ignored. Every size is derived
from the observation space and :class:`ask4help.config.HelpPolicyConfig`; none is written twice.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from torch import nn

from ask4help.config import HelpPolicyConfig
from ask4help.help.terms import EXPERT
from ask4help.rl.recurrent import masked_gru


class Ask4HelpPolicy(nn.Module):
    def __init__(self, observation_space: spaces.Dict, cfg: HelpPolicyConfig = HelpPolicyConfig()):
        super().__init__()
        self.cfg = cfg
        self.belief_size = int(observation_space["beliefs"].shape[0])
        self.num_configs = int(observation_space["reward_config"].n)
        self.uses_success_prob = "success_prob" in observation_space.spaces
        if self.uses_success_prob and cfg.success_prob_repeat < 1:
            raise ValueError("the observations carry success_prob: set success_prob_repeat >= 1")
        self.progress_keys = tuple(k for k in ("elapsed", "budget_left") if k in observation_space.spaces)
        if self.progress_keys and cfg.progress_embed < 1:
            raise ValueError(f"the observations carry {self.progress_keys}: set progress_embed >= 1")
        self.uses_agent_action = "agent_action" in observation_space.spaces
        if self.uses_agent_action and cfg.agent_action_embed < 1:
            raise ValueError("the observations carry agent_action: set agent_action_embed >= 1")
        self.prev_ask_embed = nn.Embedding(2, cfg.prev_ask_embed)
        self.expert_acted_embed = nn.Embedding(2, cfg.expert_acted_embed)
        self.reward_embed = nn.Embedding(self.num_configs, cfg.reward_config_embed)
        width = self.belief_size + cfg.prev_ask_embed + cfg.expert_acted_embed + cfg.reward_config_embed
        if self.uses_success_prob:
            width += cfg.success_prob_repeat
        if self.uses_agent_action:
            self.agent_action_embed = nn.Embedding(int(observation_space["agent_action"].n), cfg.agent_action_embed)
            width += cfg.agent_action_embed
        if self.progress_keys:
            self.progress_embed = nn.Sequential(nn.Linear(len(self.progress_keys), cfg.progress_embed), nn.ReLU())
            width += cfg.progress_embed
        self.input_size = width
        self.mlp = nn.Sequential(nn.Linear(width, width // 2), nn.ReLU(), nn.Linear(width // 2, width // 4))
        self.gru = nn.GRU(width // 4, cfg.gru_size)
        self.actor = nn.Linear(cfg.gru_size, 2)
        self.critic = nn.Linear(cfg.gru_size, 1)
        for name, p in self.gru.named_parameters():
            (nn.init.orthogonal_ if "weight" in name else nn.init.zeros_)(p)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)  # starts at about 50/50
        nn.init.zeros_(self.actor.bias)
        nn.init.orthogonal_(self.critic.weight, gain=1.0)
        nn.init.zeros_(self.critic.bias)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(1, batch_size, self.cfg.gru_size, device=self.actor.weight.device)

    def features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [
            obs["beliefs"].float().detach(),
            self.prev_ask_embed(obs["prev_ask"].long()),
            self.expert_acted_embed(obs["expert_acted"].long()),
            self.reward_embed(obs["reward_config"].long()),
        ]
        if self.uses_success_prob:
            prob = obs["success_prob"].float()
            parts.append(prob.expand(*prob.shape[:-1], self.cfg.success_prob_repeat))
        if self.uses_agent_action:
            parts.append(self.agent_action_embed(obs["agent_action"].long()))
        if self.progress_keys:
            parts.append(self.progress_embed(torch.cat([obs[k].float() for k in self.progress_keys], dim=-1)))
        return self.mlp(torch.cat(parts, dim=-1))

    def forward(self, obs, state, episode_start):
        """PPO interface: obs values (T, B, ...) -> logits (T, B, 2), values (T, B), new state."""
        out, new_state = masked_gru(self.gru, self.features(obs), state, episode_start)
        return self.actor(out), self.critic(out).squeeze(-1), new_state

    @torch.no_grad()
    def decide(self, obs, state, episode_start, deterministic: bool = False, generator=None):
        """One step for a batch (B, ...): help decisions (B,), P(expert) (B,), new state."""
        step_obs = {k: v.unsqueeze(0) for k, v in obs.items()}
        logits, _, new_state = self.forward(step_obs, state, episode_start.view(1, -1))
        probs = torch.softmax(logits[0].double(), -1)
        if deterministic:
            ask = probs.argmax(-1)
        else:
            ask = torch.multinomial(probs, 1, generator=generator).squeeze(-1)
        return ask, probs[:, EXPERT], new_state
