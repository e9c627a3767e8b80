"""Run a controller (who picks each action) over a list of episodes and collect metrics."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym

from ask4help.envs.objectnav.episodes import Episode


def run_episodes(env: gym.Env, episodes: Sequence[Episode], controller: Callable[[gym.Env], int]) -> list[dict]:
    """Run each episode to its end with ``controller(env) -> action``; one metrics dict each."""
    results = []
    for episode in episodes:
        env.reset(options={"episode": episode})
        while True:
            _, _, terminated, truncated, info = env.step(controller(env))
            if terminated or truncated:
                results.append(info["episode_metrics"])
                break
    return results
