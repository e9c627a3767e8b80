"""Bring your own task: MiniGrid's LavaGap (an environment ask4help did not write) as an
``ask4help.Task``, with an expert written here and a small recurrent agent trained by
``train_agent.py`` in this folder.

Everything a command needs is named as ``module:attribute`` (run from this folder, or put it on
``PYTHONPATH``)::

    ask4help evaluate --task lavagap:TASK --agent lavagap:make_agent --helper none --episodes 200

* ``TASK``: the env is ``MiniGrid-LavaGapS6-v0`` behind two plain gymnasium wrappers: one drops the
  text mission from the observation, one adds ``info["success"]`` (the goal was reached) and
  ``info["shortest_path_length"]`` (for SPL) on the last step. No get_state(), no fixed episode
  lists: episodes are drawn by seed.
* ``LavaExpert``: breadth-first search over (x, y, heading) with MiniGrid's left / right / forward,
  around lava and walls, from the env's current state (so it can take over mid-episode).
* ``make_agent``: the frozen agent, ``LavaAgent`` with the weights ``train_agent.py`` wrote
  (``agent.safetensors`` here, or the file named by ``$LAVAGAP_AGENT``).
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid envs)
import torch
from torch import nn

from ask4help import Task
from ask4help.agents.base import AgentStep, FrozenAgent, freeze
from ask4help.experts.base import Expert
from ask4help.rl.recurrent import masked_gru

ENV_ID = "MiniGrid-LavaGapS6-v0"
LEFT, RIGHT, FORWARD = 0, 1, 2
_STEP = {0: (1, 0), 1: (0, 1), 2: (-1, 0), 3: (0, -1)}  # MiniGrid headings: right, down, left, up


def _free(grid, x, y) -> bool:
    cell = grid.get(x, y)
    return cell is None or cell.type == "goal"


def plan(env: gym.Env) -> list[int]:
    """The shortest action sequence from the env's current state to the goal (BFS)."""
    u = env.unwrapped
    start = (*map(int, u.agent_pos), int(u.agent_dir))
    goal = next(
        (x, y)
        for x in range(u.width)
        for y in range(u.height)
        if (c := u.grid.get(x, y)) is not None and c.type == "goal"
    )
    parent = {start: None}
    queue = deque([start])
    while queue:
        s = queue.popleft()
        x, y, d = s
        if (x, y) == goal:
            actions = []
            while parent[s] is not None:
                s, a = parent[s]
                actions.append(a)
            return actions[::-1]
        dx, dy = _STEP[d]
        for a, n in ((LEFT, (x, y, (d - 1) % 4)), (RIGHT, (x, y, (d + 1) % 4)), (FORWARD, (x + dx, y + dy, d))):
            if n not in parent and _free(u.grid, n[0], n[1]):
                parent[n] = (s, a)
                queue.append(n)
    return []


class LavaExpert(Expert):
    name = "bfs"

    def act(self, env) -> int:
        path = plan(env)
        return path[0] if path else FORWARD


class Success(gym.Wrapper):
    """Adds what ask4help reads on an episode's last step: ``success`` and the shortest path length."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._shortest = len(plan(self.env))
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info = {**info, "success": bool(terminated and reward > 0), "shortest_path_length": self._shortest}
        return obs, reward, terminated, truncated, info


def make_env(split: str, seed: int | None = None) -> gym.Env:
    env = gym.make(ENV_ID)
    env = gym.wrappers.FilterObservation(env, ["image", "direction"])  # the text mission is not a tensor
    return Success(env)


class LavaAgent(FrozenAgent):
    """A small recurrent actor-critic: MiniGrid's symbolic view -> two convolutions -> GRU (its
    hidden state are the beliefs) -> actor over MiniGrid's 7 actions, critic."""

    def __init__(self, hidden: int = 64, num_actions: int = 7):
        super().__init__()
        self.num_actions, self.belief_size = num_actions, hidden
        self.embed = nn.Embedding(11 + 6 + 3, 8)
        self.conv = nn.Sequential(nn.Conv2d(8, 16, 3), nn.ReLU(), nn.Conv2d(16, 16, 3), nn.ReLU(), nn.Flatten())
        self.direction = nn.Embedding(4, 8)
        self.gru = nn.GRU(16 * 3 * 3 + 8, hidden)
        self.actor = nn.Linear(hidden, num_actions)
        self.critic = nn.Linear(hidden, 1)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(1, batch_size, self.belief_size)

    def _encode(self, obs) -> torch.Tensor:
        image = obs["image"].long()
        codes = torch.stack([image[..., 0], image[..., 1] + 11, image[..., 2] + 17], -1)
        cells = self.embed(codes).sum(-2).permute(0, 3, 1, 2)  # (N, 8, 7, 7)
        return torch.cat([self.conv(cells), self.direction(obs["direction"].long())], -1)

    def forward(self, obs, state, episode_start):
        """For PPO: obs (T, B, ...) -> logits (T, B, A), values (T, B), new state."""
        T, B = episode_start.shape
        x = self._encode({k: v.reshape(T * B, *v.shape[2:]) for k, v in obs.items()}).view(T, B, -1)
        out, state = masked_gru(self.gru, x, state, episode_start)
        return self.actor(out), self.critic(out).squeeze(-1), state

    def step(self, obs, state, episode_start) -> AgentStep:
        out, state = masked_gru(self.gru, self._encode(obs).unsqueeze(0), state, episode_start.view(1, -1))
        return AgentStep(logits=self.actor(out[0]), state=state, beliefs=out[0])


AGENT_FILE = Path(__file__).with_name("agent.safetensors")


def make_agent() -> LavaAgent:
    """The frozen agent with the weights ``train_agent.py`` wrote."""
    from ask4help.checkpoint import load_checkpoint

    path = Path(os.environ.get("LAVAGAP_AGENT", AGENT_FILE))
    state, _ = load_checkpoint(path, expect_kind="agent", expect_task="lavagap")
    agent = LavaAgent()
    agent.load_state_dict(state)
    return freeze(agent)


TASK = Task(
    name="lavagap",
    make_env=make_env,
    make_expert=LavaExpert,
    splits=("train-agent", "train-ask", "val", "test"),
    noise_actions=(LEFT, RIGHT, FORWARD),
)
