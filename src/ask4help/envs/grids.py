"""Grid helpers the worlds share."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np


def connected(free: np.ndarray) -> bool:
    """Whether the True cells of ``free`` form one 4-connected region (and there is one)."""
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free, dtype=bool)
    start = tuple(cells[0])
    seen[start] = True
    queue, n = deque([start]), 1
    w, d = free.shape
    while queue:
        x, z = queue.popleft()
        for nx, nz in ((x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)):
            if 0 <= nx < w and 0 <= nz < d and free[nx, nz] and not seen[nx, nz]:
                seen[nx, nz] = True
                n += 1
                queue.append((nx, nz))
    return n == len(cells)


UNREACHABLE = np.iinfo(np.int32).max // 2  # the distance of a pose from which no goal is reachable
END = 3  # the End action of the pose-lattice worlds (after MoveAhead, RotateLeft, RotateRight)


def lattice_distance(goal: np.ndarray, next_pose: np.ndarray) -> np.ndarray:
    """(P,) the fewest actions (End excluded) from every pose to a ``goal`` pose, where action a
    from pose p leads to ``next_pose[p, a]``: Bellman sweeps, which converge in (graph diameter)
    iterations; ``UNREACHABLE`` where no goal can be reached."""
    dist = np.where(goal, 0, UNREACHABLE).astype(np.int64)
    while True:
        new = np.minimum(dist, dist[next_pose].min(axis=1) + 1)
        if np.array_equal(new, dist):
            return dist
        dist = new


def first_actions(dist: np.ndarray, next_pose: np.ndarray) -> np.ndarray:
    """(P,) the first action of a shortest path from every pose (``dist`` from
    :func:`lattice_distance`): End at a goal pose, ties broken by the lowest action index (argmin
    takes the first minimum)."""
    return np.where(dist == 0, END, np.argmin(dist[next_pose], axis=1)).astype(np.int64)


def sample_start(poses, categories, rng: np.random.Generator, min_start_distance: int) -> tuple[int, int, int]:
    """``(category, start pose, its distance)`` of a fresh pose-lattice episode: a target category
    of ``categories`` and a free pose of ``poses`` (the scene's pose tables: ``distance``,
    ``free_poses``) at least ``min_start_distance`` actions from every success pose, drawn from
    ``rng`` in that order."""
    category = int(categories[int(rng.integers(len(categories)))])
    dist = poses.distance(category)
    free = poses.free_poses()
    free = free[dist[free] >= min_start_distance]
    p = int(free[int(rng.integers(len(free)))])
    return category, p, int(dist[p])


def sample_pose_episode(
    make: Callable, scene_id: str, poses, categories, rng: np.random.Generator, cfg, episode_id: str
):
    """``make(episode_id, scene_id, *start pose, category, shortest path length)``: a fresh pose-lattice
    episode of :func:`sample_start` (at least ``cfg.splits.min_start_distance`` actions from success; the
    length counts End), its id ``episode_id`` or ``scene/pose/category``."""
    category, p, dist = sample_start(poses, categories, rng, cfg.splits.min_start_distance)
    return make(episode_id or f"{scene_id}/{p}/{category}", scene_id, *poses.pose(p), category, dist + 1)


__all__ = [
    "END",
    "UNREACHABLE",
    "connected",
    "first_actions",
    "lattice_distance",
    "sample_pose_episode",
    "sample_start",
]
