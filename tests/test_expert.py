"""The shortest-path expert: optimal from the start and from any mid-episode pose."""

import numpy as np

from ask4help.envs.objectnav.env import ObjectNavEnv
from ask4help.envs.objectnav.episodes import load_episodes
from ask4help.experts import ShortestPathExpert


def _finish_with_expert(env, expert):
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(expert.act(env))
        steps += 1
        if term or trunc:
            return steps, info["episode_metrics"]


def test_expert_solves_every_val_episode_in_exactly_the_optimal_length():
    env, expert = ObjectNavEnv(split="val"), ShortestPathExpert()
    for episode in load_episodes("val"):
        env.reset(options={"episode": episode})
        steps, metrics = _finish_with_expert(env, expert)
        assert metrics["success"] == 1.0 and metrics["spl"] == 1.0
        assert steps == episode.shortest_path_length


def test_expert_from_random_mid_episode_poses():
    env, expert = ObjectNavEnv(split="val"), ShortestPathExpert()
    rng = np.random.default_rng(1)
    for episode in load_episodes("val")[::7]:
        env.reset(options={"episode": episode})
        for _ in range(int(rng.integers(1, 40))):  # the agent wanders (no End)
            env.step(int(rng.integers(3)))
        remaining = env.distance_to_target + 1
        before = env.step_count
        steps, metrics = _finish_with_expert(env, expert)
        assert metrics["success"] == 1.0
        assert steps == remaining and env.step_count == before + remaining


def test_expert_ties_are_deterministic():
    env, expert = ObjectNavEnv(split="val"), ShortestPathExpert()
    episode = load_episodes("val")[0]
    runs = []
    for _ in range(2):
        env.reset(options={"episode": episode})
        actions = []
        while True:
            a = expert.act(env)
            actions.append(a)
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        runs.append(actions)
    assert runs[0] == runs[1]
