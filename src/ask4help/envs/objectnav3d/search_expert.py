"""A teacher a camera-only student can imitate: search until the target is in sight, then go to it.

The task's expert (``PoseGraphExpert``) walks straight to a target it cannot see: imitating it teaches
a pixel agent to go to a *visible* target, but not how to find one (README, "The 3D ObjectNav task":
the DAgger agent's failures were search). ``SearchTeacher`` only uses what the student could have
seen along its own trajectory:

* **Memory, from the episode so far.** At each query it marks as *seen* every lattice cell in the
  camera's view (centre inside the horizontal field of view, within ``sight_range`` metres, the line
  to it crossing no wall), and whether an object of the target category has been *sighted* (its
  centre in view within ``sight_range``, the line to it crossing no wall and no other object: the
  success rule's ``pose_graph.sees`` with the longer range).
* **Sighted: the expert.** From the first sighting on it answers as the expert (the shortest path to
  a success pose, then End).
* **Not yet: the nearest frontier.** Otherwise it heads for the nearest pose (fewest actions, by a
  breadth-first search of the pose graph from the current pose) whose view holds at least
  ``min_gain`` free cells not yet seen (ties: the most unseen cells, then the lowest pose index), and
  answers the first action of a shortest path there. A turn in place is such a pose at the start,
  so it looks around before it walks; a doorway's far side is one once a room is seen.
* When nothing is left to see and the target was never sighted (occluded by furniture, or beyond
  ``sight_range`` from every cell it can see), it falls back to the expert.

It is a DAgger teacher (``train-agent --algo dagger --teacher search``), not a helper for
Ask4Help: the help loop's expert stays the exact shortest path. Its memory is per env and per
episode, so it must be asked at **every** step of an episode (DAgger does: it labels every state),
starting at the reset (``step_count == 0``). Visibility tables are computed once per scene (about a
half a second) from the env's own MiniWorld world, and each pose's breadth-first search once (3 KB); a
query is then a few array operations.

Written by hand: frontier exploration over MiniWorld's geometry with this task's view rule exists in
no library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np

from ask4help.envs.objectnav3d.pose_graph import PoseGraph, _segments_cross, sees
from ask4help.experts.base import Expert


@dataclass
class _SceneTables:
    cell_view: np.ndarray  # (P, C) bool: cell c is in the view of pose p
    free_cells: np.ndarray  # (C,) bool
    target_view: dict[int, np.ndarray] = field(default_factory=dict)  # category -> (P,) bool: sighted from p
    searches: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # pose -> BFS (int16, int8)


@dataclass
class _Memory:
    episode_id: str
    scene_id: str
    last_step: int
    seen: np.ndarray  # (C,) bool
    sighted: bool = False


def cell_view_table(world, graph: PoseGraph, hfov: float, sight_range: float) -> np.ndarray:
    """(P, C) bool: whether the centre of cell ``c`` is in the view of pose ``p`` (within
    ``sight_range`` metres, inside the horizontal field of view ``hfov`` degrees, the line to it
    crossing no wall segment). A pose always sees its own cell. Only poses on free cells see."""
    w, d = graph.width, graph.depth
    cells = np.arange(w * d)
    centres = np.stack([(cells // d + 0.5) * graph.step, (cells % d + 0.5) * graph.step], axis=1)  # (C, 2) x, z
    segs = np.asarray(world.wall_segs)[:, :, [0, 2]] if len(world.wall_segs) else np.zeros((0, 2, 2))
    free = graph.free.reshape(-1)
    view = np.zeros((w * d * 4, w * d), dtype=bool)
    cos_half = math.cos(math.radians(hfov / 2)) - 1e-9
    for c in np.flatnonzero(free):
        rel = centres - centres[c]
        dist = np.linalg.norm(rel, axis=1)
        near = dist <= sight_range + 1e-9
        clear = near.copy()
        for k in np.flatnonzero(near):
            if k != c and len(segs) and _segments_cross(centres[c], centres[k], segs[:, 0], segs[:, 1]).any():
                clear[k] = False
        for h in range(4):
            angle = h * math.pi / 2
            forward = np.array([math.cos(angle), -math.sin(angle)])
            with np.errstate(invalid="ignore", divide="ignore"):
                in_fov = np.where(dist > 1e-9, (rel @ forward) / np.maximum(dist, 1e-12) >= cos_half, True)
            view[c * 4 + h] = clear & in_fov
    return view


def bfs_first_actions(next_pose: np.ndarray, source: int) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first search of the pose graph from ``source``: (P,) the fewest actions to each pose
    (-1: unreachable) and the first action of a shortest path there (-1 at the source and where
    unreachable). Ties: the lowest predecessor pose, then MoveAhead < RotateLeft < RotateRight."""
    n = len(next_pose)
    dist = np.full(n, -1, dtype=np.int64)
    first = np.full(n, -1, dtype=np.int64)
    dist[source] = 0
    frontier = np.array([int(source)])
    depth = 0
    actions = np.arange(next_pose.shape[1])
    while frontier.size:
        nbrs = next_pose[frontier].reshape(-1)
        via = np.tile(actions, len(frontier)) if depth == 0 else np.repeat(first[frontier], len(actions))
        new = dist[nbrs] < 0
        nbrs, via = nbrs[new], via[new]
        uniq, at = np.unique(nbrs, return_index=True)
        dist[uniq] = depth + 1
        first[uniq] = via[at]
        frontier = uniq
        depth += 1
    return dist, first


class SearchTeacher(Expert):
    """See the module docstring. ``sight_range``: metres within which cells count as seen and a
    target as sighted (4 m: a 0.5 m object is then still about 5 pixels wide in the 80 x 60 frame);
    ``min_gain``: the fewest unseen free cells a pose must show to be worth walking to."""

    name = "search-teacher"

    def __init__(self, sight_range: float = 4.0, min_gain: int = 4):
        self.sight_range = float(sight_range)
        self.min_gain = int(min_gain)
        self._tables: dict[str, _SceneTables] = {}
        self._memory: dict[int, _Memory] = {}

    def tables(self, task) -> _SceneTables:
        scene = task.episode.scene_id
        if scene not in self._tables:
            from ask4help.envs.objectnav3d.world import horizontal_fov

            self._tables[scene] = _SceneTables(
                cell_view_table(task, task.graph, horizontal_fov(task.nav), self.sight_range),
                task.graph.free.reshape(-1).copy(),
            )
        tables = self._tables[scene]
        category = int(task.episode.category)
        if category not in tables.target_view:
            tables.target_view[category] = self._target_view(task, category)
        return tables

    def _target_view(self, task, category: int) -> np.ndarray:
        from ask4help.envs.objectnav3d.world import horizontal_fov

        graph = task.graph
        nav = replace(task.nav, success_distance=self.sight_range)
        hfov = horizontal_fov(task.nav)
        sighted = np.zeros(graph.num_poses, dtype=bool)
        targets = [k for k, (_, _, c, _) in enumerate(task.house.objects) if int(c) == category]
        for p in graph.free_poses():
            i, j, h = graph.pose(p)
            xz = task.lattice_pos(i, j)[[0, 2]]
            sighted[p] = any(sees(task, xz, h, k, nav, hfov) for k in targets)
        return sighted

    def memory(self, task) -> _Memory:
        """This env's memory of its current episode (a fresh one at a reset or a new episode)."""
        key = id(task)
        ep = task.episode
        mem = self._memory.get(key)
        if (
            mem is None
            or task.step_count == 0
            or task.step_count < mem.last_step
            or mem.episode_id != ep.episode_id
            or mem.scene_id != ep.scene_id
        ):
            mem = _Memory(
                ep.episode_id,
                ep.scene_id,
                int(task.step_count),
                np.zeros(task.graph.width * task.graph.depth, dtype=bool),
            )
            self._memory[key] = mem
        return mem

    def act(self, env: gym.Env) -> int:
        task = env.unwrapped
        graph = task.graph
        tables = self.tables(task)
        mem = self.memory(task)
        p = int(task.pose_index)
        mem.last_step = int(task.step_count)
        mem.seen |= tables.cell_view[p]
        mem.sighted = mem.sighted or bool(tables.target_view[int(task.episode.category)][p])
        expert = int(graph.expert_actions(task.episode.category)[p])
        if mem.sighted:
            return expert
        gain = (tables.cell_view & (tables.free_cells & ~mem.seen)).sum(axis=1)
        if p not in tables.searches:  # the world is static: one search per pose and scene, kept small
            dist, first = bfs_first_actions(graph.next_pose, p)
            tables.searches[p] = (dist.astype(np.int16), first.astype(np.int8))
        dist, first = tables.searches[p]
        ok = (gain >= self.min_gain) & (dist > 0)
        if not ok.any():
            return expert  # nothing left to see: the target is hidden from every view
        nearest = dist[ok].min()
        best = np.flatnonzero(ok & (dist == nearest))
        goal = best[np.argmax(gain[best])]  # the first of the largest: the lowest pose index
        return int(first[goal])


__all__ = ["SearchTeacher", "bfs_first_actions", "cell_view_table"]
