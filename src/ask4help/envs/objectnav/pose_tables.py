"""Per-scene lookup tables over the pose graph (x, y, heading), computed once and cached.

The world is static (no pick-up or toggle), so everything the task needs is a function of the
pose: the egocentric observation, the pose after each action, and which object categories are
within one cell *and visible*. We compute these once per scene with MiniGrid's own
``gen_obs_grid`` (its occlusion and encoding, not a copy) and then every step, success check and
expert query is an array lookup. Distance fields (shortest number of actions to the nearest
success pose of a category) are computed by vectorised Bellman sweeps over the whole pose array.

Written by hand because no library provides shortest paths over MiniGrid's (x, y, heading) graph
with MiniGrid's exact visibility rule as the goal test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from minigrid.core.mission import MissionSpace
from minigrid.minigrid_env import MiniGridEnv

from ask4help.config import SceneConfig, SplitConfig
from ask4help.envs.grids import first_actions, lattice_distance
from ask4help.envs.objectnav.categories import category_of
from ask4help.envs.objectnav.scenes import Scene, load_scene

# MiniGrid headings: 0 = +x (east), 1 = +y (south), 2 = -x (west), 3 = -y (north)
DIR_VEC = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)])

MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, END = 0, 1, 2, 3
ACTION_NAMES = ("MoveAhead", "RotateLeft", "RotateRight", "End")


class _Probe(MiniGridEnv):
    """A bare MiniGrid env used only to evaluate ``gen_obs_grid`` at arbitrary poses."""

    def __init__(self, size: int, view_size: int):
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "probe"),
            grid_size=size,
            agent_view_size=view_size,
            see_through_walls=False,
            max_steps=1,
        )

    def _gen_grid(self, width, height):  # pragma: no cover - never reset
        raise NotImplementedError


@dataclass
class PoseTables:
    scene: Scene
    width: int
    height: int
    free: np.ndarray  # (W, H) bool
    obs_image: np.ndarray  # (P, V, V, 3) uint8, MiniGrid symbolic encoding
    next_pose: np.ndarray  # (P, 3) int64: pose after MoveAhead, RotateLeft, RotateRight
    visible_categories: np.ndarray  # (P,) int64 bit mask of categories visible within 1 cell
    _distance: dict[int, np.ndarray] = field(default_factory=dict)
    _expert: dict[int, np.ndarray] = field(default_factory=dict)

    # pose <-> index
    def index(self, x: int, y: int, d: int) -> int:
        return (x * self.height + y) * 4 + d

    def pose(self, p: int) -> tuple[int, int, int]:
        cell, d = divmod(int(p), 4)
        x, y = divmod(cell, self.height)
        return x, y, d

    def free_poses(self) -> np.ndarray:
        cells = np.repeat(self.free.reshape(-1), 4)
        return np.flatnonzero(cells)

    def is_success(self, p, category: int):
        return (self.visible_categories[p] >> category) & 1 == 1

    def distance(self, category: int) -> np.ndarray:
        """(P,) shortest number of actions (End excluded) to a success pose for ``category``."""
        if category not in self._distance:
            success = self.is_success(np.arange(len(self.visible_categories)), category)
            self._distance[category] = lattice_distance(success, self.next_pose)
        return self._distance[category]

    def expert_actions(self, category: int) -> np.ndarray:
        """(P,) the shortest-path action from every pose: End at success poses, ties broken in
        the fixed order MoveAhead < RotateLeft < RotateRight."""
        if category not in self._expert:
            self._expert[category] = first_actions(self.distance(category), self.next_pose)
        return self._expert[category]


def compute_pose_tables(scene: Scene, view_size: int = 7) -> PoseTables:
    """Lookup tables for any scene (also a hand-built one); see the module docstring."""
    grid = scene.grid
    w, h = grid.width, grid.height
    probe = _Probe(w, view_size)
    probe.grid = grid
    probe.carrying = None
    free = np.array([[grid.get(x, y) is None for y in range(h)] for x in range(w)])
    n = w * h * 4
    obs = np.zeros((n, view_size, view_size, 3), dtype=np.uint8)
    next_pose = np.repeat(np.arange(n)[:, None], 3, axis=1)
    visible = np.zeros(n, dtype=np.int64)
    objects = [(ox, oy, c) for ox, oy, c in scene.objects]
    for x in range(w):
        for y in range(h):
            if not free[x, y]:
                continue
            for d in range(4):
                p = (x * h + y) * 4 + d
                probe.agent_pos = (x, y)
                probe.agent_dir = d
                view, vis = probe.gen_obs_grid()
                obs[p] = view.encode(vis)
                fx, fy = x + DIR_VEC[d][0], y + DIR_VEC[d][1]
                if free[fx, fy]:
                    next_pose[p, MOVE_AHEAD] = (fx * h + fy) * 4 + d
                next_pose[p, ROTATE_LEFT] = (x * h + y) * 4 + (d - 1) % 4
                next_pose[p, ROTATE_RIGHT] = (x * h + y) * 4 + (d + 1) % 4
                for ox, oy, c in objects:
                    if max(abs(ox - x), abs(oy - y)) != 1:
                        continue
                    rel = probe.relative_coords(ox, oy)
                    if rel is not None and vis[rel[0], rel[1]]:
                        assert category_of(grid.get(ox, oy)) == c
                        visible[p] |= 1 << c
    return PoseTables(scene, w, h, free, obs, next_pose, visible)


_TABLES: dict[tuple, PoseTables] = {}  # kept for the process: every scene's tables are a few hundred kB


def pose_tables(
    scene_id: str,
    scene_cfg: SceneConfig = SceneConfig(),
    splits: SplitConfig = SplitConfig(),
    view_size: int = 7,
) -> PoseTables:
    """The (cached) lookup tables of a scene."""
    key = (scene_id, scene_cfg, splits, view_size)
    if key not in _TABLES:
        _TABLES[key] = compute_pose_tables(load_scene(scene_id, scene_cfg, splits), view_size)
    return _TABLES[key]


def has_pose_tables(scene_id: str, scene_cfg: SceneConfig, splits: SplitConfig, view_size: int) -> bool:
    return (scene_id, scene_cfg, splits, view_size) in _TABLES


def keep_pose_tables(
    scene_id: str, scene_cfg: SceneConfig, splits: SplitConfig, view_size: int, tables: PoseTables
) -> None:
    """Keep tables computed in another process (:func:`ask4help.envs.objectnav.batched.warm_split`)."""
    _TABLES[(scene_id, scene_cfg, splits, view_size)] = tables
