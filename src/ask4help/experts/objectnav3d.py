"""The exact shortest-path expert of the 3D ObjectNav task (our NavMesh expert for MiniWorld houses).

Each query is a table lookup in the scene's pose graph (``envs/objectnav3d/pose_graph.py``: positions
on the MoveAhead lattice x the four headings, collisions by MiniWorld's own geometry, one distance
field per target category to its success poses): End at a success pose, else the first action of a
shortest path, ties broken MoveAhead < RotateLeft < RotateRight. It answers from any pose at any time.
"""

from __future__ import annotations

import gymnasium as gym

from ask4help.experts.base import Expert


class PoseGraphExpert(Expert):
    name = "pose-graph"

    def act(self, env: gym.Env) -> int:
        task = env.unwrapped
        return int(task.graph.expert_actions(task.episode.category)[task.pose_index])
