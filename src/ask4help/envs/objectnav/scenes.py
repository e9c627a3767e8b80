"""Procedurally generated multi-room houses and their splits.

A scene id is ``"<split>-<i>"`` with split in ``train``, ``val``, ``test``. The layout is a pure
function of (``SceneConfig``, split, i): rooms by binary space partition, one doorway per dividing
wall, furniture blocks (yellow MiniGrid walls) inside rooms, and ``categories_per_scene`` objects of
distinct categories (any of them can be the target; the others are distractors). Every free cell
is reachable and every object has a free cell facing it, so every category present is findable.

The ``train`` scenes are divided into ``train-agent`` (first 75%, for the frozen agent) and
``train-ask`` (last 25%, for the Ask4Help policy), as in the paper.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from minigrid.core.grid import Grid
from minigrid.core.world_object import Wall

from ask4help.config import SceneConfig, SplitConfig
from ask4help.envs.objectnav.categories import NUM_CATEGORIES, make_object
from ask4help.envs.splits import SPLIT_CODE as _SPLIT_CODE
from ask4help.envs.splits import SPLITS  # noqa: F401  (the task modules read it here)
from ask4help.envs.splits import parse_scene_id as parse_ids
from ask4help.envs.splits import split_scene_ids as scene_ids_of

FURNITURE_COLOUR = "yellow"


@dataclass(frozen=True)
class Scene:
    scene_id: str
    grid: Grid  # shared, never mutated (the task has no pick-up or toggle actions)
    objects: tuple[tuple[int, int, int], ...]  # (x, y, category)

    @property
    def categories(self) -> tuple[int, ...]:
        return tuple(sorted({c for _, _, c in self.objects}))


def split_scene_ids(split: str, splits: SplitConfig = SplitConfig()) -> list[str]:
    """Scene ids of a split, e.g. ``split_scene_ids("val") == ["val-0", ..., "val-14"]``."""
    return scene_ids_of(split, splits)


def parse_scene_id(scene_id: str, splits: SplitConfig = SplitConfig()) -> tuple[str, int]:
    return parse_ids(scene_id, splits)


@lru_cache(maxsize=512)
def load_scene(scene_id: str, cfg: SceneConfig = SceneConfig(), splits: SplitConfig = SplitConfig()) -> Scene:
    """The scene with this id: same layout and objects every time."""
    split, idx = parse_scene_id(scene_id, splits)
    rng = np.random.default_rng([cfg.layout_seed, _SPLIT_CODE[split], idx])
    for _ in range(1000):
        scene = _try_generate(scene_id, cfg, rng)
        if scene is not None:
            return scene
    raise RuntimeError(f"could not generate scene {scene_id} with {cfg}")  # pragma: no cover


# --------------------------------------------------------------------------- generation
def _free_mask(grid: Grid) -> np.ndarray:
    return np.array([[grid.get(x, y) is None for y in range(grid.height)] for x in range(grid.width)])


def _connected(free: np.ndarray) -> bool:
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free)
    start = tuple(cells[0])
    seen[start] = True
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if free[nx, ny] and not seen[nx, ny]:
                seen[nx, ny] = True
                queue.append((nx, ny))
    return bool(seen.sum() == free.sum())


def _partition(rng: np.random.Generator, cfg: SceneConfig):
    """Binary space partition of the interior into rooms; returns rooms and dividing walls."""
    rooms = [(1, 1, cfg.size - 2, cfg.size - 2)]  # (x0, y0, w, h) interiors
    walls = []  # (vertical: bool, fixed coord, start, length, door offset)
    while len(rooms) < cfg.max_rooms:
        splittable = [r for r in rooms if max(r[2], r[3]) >= 2 * cfg.min_room + 1]
        if not splittable:
            break
        room = splittable[rng.integers(len(splittable))]
        x0, y0, w, h = room
        vertical = w > h or (w == h and rng.random() < 0.5)
        side = w if vertical else h
        cut = int(rng.integers(cfg.min_room, side - cfg.min_room))  # cells before the wall
        rooms.remove(room)
        if vertical:
            wx = x0 + cut
            rooms += [(x0, y0, cut, h), (wx + 1, y0, w - cut - 1, h)]
            walls.append((True, wx, y0, h, int(rng.integers(h))))
        else:
            wy = y0 + cut
            rooms += [(x0, y0, w, cut), (x0, wy + 1, w, h - cut - 1)]
            walls.append((False, wy, x0, w, int(rng.integers(w))))
    return rooms, walls


def _try_generate(scene_id: str, cfg: SceneConfig, rng: np.random.Generator) -> Scene | None:
    grid = Grid(cfg.size, cfg.size)
    grid.wall_rect(0, 0, cfg.size, cfg.size)
    rooms, walls = _partition(rng, cfg)
    for vertical, fixed, start, length, door in walls:
        for k in range(length):
            if k != door:
                x, y = (fixed, start + k) if vertical else (start + k, fixed)
                grid.set(x, y, Wall())
    if not _connected(_free_mask(grid)):
        return None

    lo, hi = cfg.furniture_per_room
    for x0, y0, w, h in rooms:
        for _ in range(int(rng.integers(lo, hi + 1))):
            fw, fh = [(1, 1), (1, 2), (2, 1), (2, 2)][rng.integers(4)]
            if fw > w - 2 or fh > h - 2:
                continue
            fx = x0 + 1 + int(rng.integers(w - fw - 1))
            fy = y0 + 1 + int(rng.integers(h - fh - 1))
            cells = [(fx + i, fy + j) for i in range(fw) for j in range(fh)]
            if any(grid.get(*c) is not None for c in cells):
                continue
            for c in cells:
                grid.set(*c, Wall(FURNITURE_COLOUR))
            if not _connected(_free_mask(grid)):
                for c in cells:
                    grid.set(*c, None)

    categories = rng.choice(NUM_CATEGORIES, size=cfg.categories_per_scene, replace=False)
    objects = []
    for cat in categories:
        for _ in range(50):
            free = _free_mask(grid)
            cells = np.argwhere(free)
            x, y = (int(v) for v in cells[rng.integers(len(cells))])
            free[x, y] = False
            neighbours = [free[x + 1, y], free[x - 1, y], free[x, y + 1], free[x, y - 1]]
            if any(neighbours) and _connected(free):
                grid.set(x, y, make_object(int(cat)))
                objects.append((x, y, int(cat)))
                break
        else:
            return None
    return Scene(scene_id=scene_id, grid=grid, objects=tuple(objects))
