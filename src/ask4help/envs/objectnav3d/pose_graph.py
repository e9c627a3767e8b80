"""The discretised pose graph of a house: collisions, the success rule and exact shortest paths.

Poses are (lattice cell ``(i, j)``, heading 0..3); pose index ``p = (i * D + j) * 4 + h``. The world
is static, so everything the task needs is a function of the pose and is computed once per house:

* **free cells**: MiniWorld's own ``intersect`` (the agent's collision circle against the wall
  segments and every entity's circle) at each cell centre;
* **next pose** after MoveAhead / RotateLeft / RotateRight: MoveAhead goes one cell along the
  heading when that cell is free, else the agent stays (as MiniWorld's ``move_agent``, which tests
  the end position; a step shorter than the agent's diameter cannot pass through a wall or object);
* **success poses** per category (:func:`sees`);
* **distance fields** (actions to the nearest success pose, by vectorised Bellman sweeps over the
  whole pose array) and the expert's action from every pose, so every step and every expert query
  is a table lookup.

Written by hand because no library gives shortest paths over MiniWorld's poses with this task's
success rule as the goal test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ask4help.config import Nav3DConfig
from ask4help.envs.grids import UNREACHABLE, first_actions, lattice_distance

MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, END = 0, 1, 2, 3
ACTION_NAMES = ("MoveAhead", "RotateLeft", "RotateRight", "End")
_STEPS = np.array([(1, 0), (0, -1), (-1, 0), (0, 1)])  # (di, dj) of headings 0..3 (world.HEADING_STEPS)


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether segment a-b (2,) meets any segment c-d ((N, 2) each), touching included."""

    def orient(p, q, r):
        return np.sign(
            (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
        )

    o1, o2 = orient(a, b, c), orient(a, b, d)
    o3, o4 = orient(c, d, a), orient(c, d, b)
    return (o1 != o2) & (o3 != o4)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points p (N, 2) to segment a-b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def sees(world, xz: np.ndarray, heading: int, target: int, nav: Nav3DConfig, hfov: float) -> bool:
    """The success rule: the target entity ``world.entities[target]`` is within
    ``nav.success_distance`` of the agent at ``xz`` (centre to centre) **and in the camera's view**:
    its centre lies inside the horizontal field of view ``hfov`` (degrees) around ``heading``, and the
    straight line from the agent to it crosses no wall segment and passes through no other entity."""
    ent = world.entities[target]
    obj = np.array([ent.pos[0], ent.pos[2]])
    rel = obj - xz
    dist = float(np.linalg.norm(rel))
    if dist > nav.success_distance + 1e-9:
        return False
    angle = heading * math.pi / 2
    forward = np.array([math.cos(angle), -math.sin(angle)])
    if dist > 1e-9 and float(rel @ forward) / dist < math.cos(math.radians(hfov / 2)) - 1e-9:
        return False
    segs = np.asarray(world.wall_segs)[:, :, [0, 2]]
    if len(segs) and _segments_cross(xz, obj, segs[:, 0], segs[:, 1]).any():
        return False
    others = [e for k, e in enumerate(world.entities) if k != target]
    if others:
        centres = np.array([[e.pos[0], e.pos[2]] for e in others])
        radii = np.array([e.radius for e in others])
        if (_point_segment_distance(centres, xz, obj) < radii).any():
            return False
    return True


@dataclass
class PoseGraph:
    width: int
    depth: int
    step: float
    free: np.ndarray  # (W, D) bool
    next_pose: np.ndarray  # (P, 3) int64: the pose after MoveAhead, RotateLeft, RotateRight
    success: dict[int, np.ndarray]  # category -> (P,) bool
    _distance: dict[int, np.ndarray] = field(default_factory=dict)
    _expert: dict[int, np.ndarray] = field(default_factory=dict)
    _geodesic: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def num_poses(self) -> int:
        return self.width * self.depth * 4

    def index(self, i: int, j: int, h: int) -> int:
        return (int(i) * self.depth + int(j)) * 4 + int(h)

    def pose(self, p: int) -> tuple[int, int, int]:
        cell, h = divmod(int(p), 4)
        i, j = divmod(cell, self.depth)
        return i, j, h

    def free_poses(self) -> np.ndarray:
        return np.flatnonzero(np.repeat(self.free.reshape(-1), 4))

    def is_success(self, p, category: int):
        mask = self.success.get(int(category))
        return False if mask is None else mask[p]

    def distance(self, category: int) -> np.ndarray:
        """(P,) the fewest actions (End excluded) to a success pose of ``category``."""
        category = int(category)
        if category not in self._distance:
            goal = self.success.get(category, np.zeros(self.num_poses, dtype=bool))
            self._distance[category] = lattice_distance(goal, self.next_pose)
        return self._distance[category]

    def expert_actions(self, category: int) -> np.ndarray:
        """(P,) the first action of a shortest path from every pose: End at a success pose, ties
        broken MoveAhead < RotateLeft < RotateRight."""
        category = int(category)
        if category not in self._expert:
            self._expert[category] = first_actions(self.distance(category), self.next_pose)
        return self._expert[category]

    def geodesic(self, category: int) -> np.ndarray:
        """(W * D,) metres along the lattice (MoveAheads x step) from each cell to the nearest cell
        with a success pose of ``category`` (the episode's ``dist_to_target``)."""
        category = int(category)
        if category not in self._geodesic:
            goal = self.success.get(category, np.zeros(self.num_poses, dtype=bool)).reshape(-1, 4).any(1)
            nbrs = np.stack([self.next_pose[h::4, MOVE_AHEAD] // 4 for h in range(4)], axis=1)  # (W*D, 4) cells
            dist = np.where(goal, 0, UNREACHABLE).astype(np.int64)
            while True:
                new = np.minimum(dist, dist[nbrs].min(axis=1) + 1)
                if np.array_equal(new, dist):
                    break
                dist = new
            self._geodesic[category] = np.where(dist >= UNREACHABLE, np.inf, dist * self.step)
        return self._geodesic[category]


def build_pose_graph(world, nav: Nav3DConfig, hfov: float) -> PoseGraph:
    """The pose graph of the house ``world`` holds (see the module docstring)."""
    from ask4help.envs.objectnav3d.categories import NUM_CATEGORIES

    house = world.house
    w, d = house.width, house.depth
    free = world.free_lattice()
    n = w * d * 4
    p = np.arange(n)
    cell, h = p // 4, p % 4
    i, j = cell // d, cell % d
    ni, nj = i + _STEPS[h, 0], j + _STEPS[h, 1]
    inside = (ni >= 0) & (ni < w) & (nj >= 0) & (nj < d)
    ok = inside & free[np.clip(ni, 0, w - 1), np.clip(nj, 0, d - 1)] & free[i, j]
    ahead = np.where(ok, (ni * d + nj) * 4 + h, p)
    left = cell * 4 + (h + 1) % 4
    right = cell * 4 + (h - 1) % 4
    next_pose = np.stack([ahead, left, right], axis=1).astype(np.int64)

    success: dict[int, np.ndarray] = {}
    reach = nav.success_distance + 1e-9
    for target, (ox, oz, category, _) in enumerate(house.objects):
        assert 0 <= category < NUM_CATEGORIES
        mask = success.setdefault(int(category), np.zeros(n, dtype=bool))
        for ci in range(w):
            for cj in range(d):
                xz = world.lattice_pos(ci, cj)[[0, 2]]
                if not free[ci, cj] or np.hypot(xz[0] - ox, xz[1] - oz) > reach:
                    continue
                for hh in range(4):
                    if sees(world, xz, hh, target, nav, hfov):
                        mask[(ci * d + cj) * 4 + hh] = True
    return PoseGraph(w, d, nav.step, free, next_pose, success)


__all__ = [
    "ACTION_NAMES",
    "END",
    "MOVE_AHEAD",
    "PoseGraph",
    "ROTATE_LEFT",
    "ROTATE_RIGHT",
    "UNREACHABLE",
    "build_pose_graph",
    "sees",
]
