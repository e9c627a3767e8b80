"""Rearrangement episodes: where the objects are at the start and where they belong (the goal).

An episode of scene ``s`` holds the goal cells of the scene's pickupables and the goal openness of
its openables (the *walkthrough* state), the start cells and openness (the *unshuffled* state the
agent must fix), and the agent's start pose.

How many objects differ follows the original data generation (``datagen_runner.py``): episode
``i`` of ``K`` per scene changes ``1 + floor(max_changed * i / K)`` objects, one of them an
openable's openness on odd ``i`` (scenes with openables), the others moved pickupables. Moved
objects never start on any object's goal cell, the free floor is one connected region in the goal
state and in the start state, and every object has a free neighbour cell (a pose facing it) in
both, so every episode is solvable from its start.

Training splits draw ``i`` uniformly per episode. The ``val`` and ``test`` lists are fixed and
versioned (``ask4help/data/episodes/rearrangement/<split>.json``: 15 scenes x 20 episodes = 300
each); :func:`write_fixed_lists` regenerates them and a test checks that the shipped files equal a
fresh generation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ask4help.config import RearrangementConfig
from ask4help.envs.episode_lists import EpisodeLists, per_scene
from ask4help.envs.grids import connected
from ask4help.envs.rearrangement.scenes import RoomScene, load_scene, split_scene_ids

FIXED_SPLITS = ("val", "test")
Cell = tuple[int, int]


@dataclass(frozen=True)
class Episode:
    episode_id: str
    scene_id: str
    x: int  # the agent's start pose
    y: int
    direction: int
    start_cells: tuple[Cell, ...]  # per pickupable of the scene (in the scene's order)
    goal_cells: tuple[Cell, ...]
    start_open: tuple[bool, ...]  # per openable of the scene
    goal_open: tuple[bool, ...]

    @property
    def num_changed(self) -> int:
        moved = sum(s != g for s, g in zip(self.start_cells, self.goal_cells))
        return moved + sum(s != g for s, g in zip(self.start_open, self.goal_open))


def scene_for(scene_id: str, cfg: RearrangementConfig) -> RoomScene:
    return load_scene(scene_id, cfg.room, cfg.splits)


def _pick(rng: np.random.Generator, free: np.ndarray) -> Cell:
    cells = np.argwhere(free)
    x, y = cells[rng.integers(len(cells))]
    return int(x), int(y)


def _place(rng, occupied: np.ndarray, allowed: np.ndarray) -> Cell | None:
    """A random cell free in ``occupied`` and ``allowed`` whose occupation keeps the free floor
    connected (``occupied`` is updated), or None."""
    for _ in range(30):
        if not (allowed & ~occupied).any():
            return None
        c = _pick(rng, allowed & ~occupied)
        occupied[c] = True
        if connected(~occupied):
            return c
        occupied[c] = False
    return None


def _faceable(occupied: np.ndarray, cells) -> bool:
    """Whether every cell of ``cells`` has a free 4-neighbour (a pose that faces it)."""
    return all(
        not (occupied[x + 1, y] and occupied[x - 1, y] and occupied[x, y + 1] and occupied[x, y - 1]) for x, y in cells
    )


def _try_sample(
    scene: RoomScene, rng: np.random.Generator, cfg: RearrangementConfig, index: int, episode_id: str
) -> Episode | None:
    k_total = cfg.splits.episodes_per_scene
    n_changed = 1 + (cfg.max_changed * index) // k_total
    n_open, n_pick = len(scene.openables), len(scene.kinds)
    open_changed = index % 2 == 1 and n_open > 0
    n_moved = min(n_changed - int(open_changed), n_pick)
    if n_moved == 0 and not open_changed:
        n_moved = 1
    base = scene.walls.copy()
    for x, y, _ in scene.openables:
        base[x, y] = True
    everywhere = np.ones_like(base)
    occupied = base.copy()
    goal = []
    for _ in range(n_pick):
        c = _place(rng, occupied, everywhere)
        if c is None:
            return None
        goal.append(c)
    goal_occupied = occupied.copy()
    openables = [(x, y) for x, y, _ in scene.openables]
    moved = set(int(j) for j in rng.choice(n_pick, size=n_moved, replace=False))
    occupied = base.copy()
    for j, c in enumerate(goal):
        if j not in moved:
            occupied[c] = True
    not_a_goal = np.ones_like(base)
    for c in goal:
        not_a_goal[c] = False
    start = list(goal)
    for j in sorted(moved):
        c = _place(rng, occupied, not_a_goal)
        if c is None:
            return None
        start[j] = c
    goal_open = tuple(bool(v) for v in rng.random(n_open) < 0.5)
    start_open = list(goal_open)
    if open_changed:
        j = int(rng.integers(n_open))
        start_open[j] = not start_open[j]
    if not (_faceable(occupied, start + openables) and _faceable(goal_occupied, goal + openables)):
        return None
    x, y = _pick(rng, ~occupied)
    return Episode(
        episode_id, scene.scene_id, x, y, int(rng.integers(4)), tuple(start), tuple(goal), tuple(start_open), goal_open
    )


def sample_episode(
    scene_id: str,
    rng: np.random.Generator,
    cfg: RearrangementConfig = RearrangementConfig(),
    index: int | None = None,
    episode_id: str = "",
) -> Episode:
    """A random episode of ``scene_id``; ``index`` (0..episodes_per_scene-1) sets how many objects
    differ (drawn uniformly when None)."""
    scene = scene_for(scene_id, cfg)
    if index is None:
        index = int(rng.integers(cfg.splits.episodes_per_scene))
    for _ in range(1000):
        episode = _try_sample(scene, rng, cfg, index, episode_id or f"{scene_id}/i{index}")
        if episode is not None:
            return episode
    raise RuntimeError(f"could not sample an episode of {scene_id} with {cfg}")  # pragma: no cover


def generate_episodes(split: str, cfg: RearrangementConfig = RearrangementConfig()) -> list[Episode]:
    """The deterministic episode list of a split (``episodes_per_scene`` per scene)."""
    return per_scene(
        split_scene_ids(split, cfg.splits),
        cfg.splits,
        lambda scene_id, rng, k: sample_episode(scene_id, rng, cfg, index=k, episode_id=f"{scene_id}/{k}"),
    )


LISTS = EpisodeLists("rearrangement", FIXED_SPLITS, generate_episodes, Episode, RearrangementConfig())
# a split's versioned list as text, every fixed list rewritten, a split's episodes (see EpisodeLists)
episode_file, write_fixed_lists, load_episodes = LISTS.text, LISTS.write, LISTS.load
