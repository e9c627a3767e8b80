"""An adapter for the agents people already have: sb3-contrib's ``RecurrentPPO`` as a FrozenAgent.

``pip install ask4help[sb3]`` (stable-baselines3 and sb3-contrib). The adapter runs the model's
own actor path, ``features -> LSTM (reset at episode starts) -> MLP -> action distribution``,
so its action distribution is the model's (tested to 1e-5 against
``policy.get_distribution``); the **beliefs** are the actor LSTM's hidden state ``h`` of its last
layer, which is what Ask4Help reads. The recurrent state is ``(h, c)`` stacked on a leading
axis: ``(2, layers, B, H)``. Only discrete action spaces are supported (the help loop mixes the
agent's and the expert's discrete actions)::

    from sb3_contrib import RecurrentPPO
    from ask4help.agents.sb3 import RecurrentPPOAgent

    def make_agent():                       # --agent mymodule:make_agent
        return RecurrentPPOAgent(RecurrentPPO.load("my_model.zip"))

Written by hand because sb3-contrib has no API for one batched step with per-env episode starts
that also returns the LSTM output; the few lines below call its own methods in its own order.
"""

from __future__ import annotations

import torch

from ask4help.agents.base import AgentStep, FrozenAgent, freeze
from ask4help.errors import Ask4HelpError


class RecurrentPPOAgent(FrozenAgent):
    """An sb3-contrib ``RecurrentPPO`` model (or its policy) as a frozen agent: its own actor path
    gives the action distribution, the actor LSTM's last-layer hidden state the beliefs."""

    def __init__(self, model):
        super().__init__()
        from gymnasium import spaces

        policy = getattr(model, "policy", model)
        if not hasattr(policy, "lstm_actor"):
            raise Ask4HelpError(
                f"RecurrentPPOAgent needs an sb3-contrib RecurrentPPO model, got {type(model).__name__}"
            )
        if not isinstance(policy.action_space, spaces.Discrete):
            raise Ask4HelpError(
                f"RecurrentPPOAgent supports Discrete action spaces, the model has {policy.action_space}"
            )
        self.policy = policy
        self.num_actions = int(policy.action_space.n)
        self.belief_size = int(policy.lstm_actor.hidden_size)
        self._layers = int(policy.lstm_actor.num_layers)
        freeze(self)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(2, self._layers, batch_size, self.belief_size, device=self.policy.device)

    @torch.no_grad()
    def step(self, obs, state, episode_start) -> AgentStep:
        from gymnasium import spaces
        from stable_baselines3.common.policies import ActorCriticPolicy

        p = self.policy
        obs = {k: v.to(p.device) for k, v in obs.items()}
        if not isinstance(p.observation_space, spaces.Dict):
            obs = obs["obs"]  # a plain (Box) observation reaches agents as {"obs": ...}
        features = super(ActorCriticPolicy, p).extract_features(obs, p.pi_features_extractor)
        latent, (h, c) = p._process_sequence(
            features, (state[0], state[1]), episode_start.float().to(p.device), p.lstm_actor
        )
        dist = p._get_action_dist_from_latent(p.mlp_extractor.forward_actor(latent))
        return AgentStep(logits=dist.distribution.logits, state=torch.stack([h, c]), beliefs=h[-1])


__all__ = ["RecurrentPPOAgent"]
