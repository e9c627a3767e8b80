"""The exact shortest-path expert (our stand-in for RoboTHOR's NavMesh expert).

Each query is a table lookup in the scene's precomputed per-category action table (see
``envs/objectnav/pose_tables.py``): End at a success pose, otherwise the first action of a
shortest path to the nearest success pose, ties broken MoveAhead < RotateLeft < RotateRight.
"""

from __future__ import annotations

import gymnasium as gym

from ask4help.experts.base import Expert


class ShortestPathExpert(Expert):
    name = "shortest-path"

    def act(self, env: gym.Env) -> int:
        task = env.unwrapped
        return int(task.tables.expert_actions(task.episode.category)[task.pose_index])
