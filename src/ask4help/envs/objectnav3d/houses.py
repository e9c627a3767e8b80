"""What a house is (rooms, doorways, objects, furniture) and its room layout.

A house is a ``width x depth`` rectangle of lattice cells (``Nav3DConfig.step`` metres each) cut into
rooms by binary space partition. Every dividing wall gets one doorway (``House3DConfig.door_width``,
centred on a cell centre) between two rooms that face each other across it, so every room is
reachable. Each room draws its own wall, floor and ceiling textures from MiniWorld's.

The layout is a pure function of the random generator (no GL); where the objects and furniture
stand is decided in ``scenes.py``, which needs MiniWorld's geometry to check each placement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ask4help.config import House3DConfig

WALL_TEXTURES = ("brick_wall", "cinder_blocks", "concrete", "drywall", "marble", "stucco", "wood", "wood_planks")
FLOOR_TEXTURES = ("floor_tiles_bw", "wood_planks", "concrete_tiles", "marble", "wood", "asphalt")
CEILING_TEXTURES = ("ceiling_tiles", "ceiling_tile_noborder", "concrete_tiles")


@dataclass(frozen=True)
class Room3D:
    x0: int  # cell boundaries: the room spans cells x0..x1-1, z0..z1-1
    z0: int
    x1: int
    z1: int
    wall_tex: str
    floor_tex: str
    ceil_tex: str

    @property
    def area(self) -> int:
        return (self.x1 - self.x0) * (self.z1 - self.z0)


@dataclass(frozen=True)
class Door:
    room_a: int  # the room before the wall (smaller x or z) ...
    room_b: int  # ... and the room after it
    vertical: bool  # True: the wall is x = line (the doorway spans z); False: z = line
    line: int  # the wall's cell boundary
    centre: float  # the doorway's centre along the wall, in cells (a cell centre: c + 0.5)


@dataclass(frozen=True)
class House:
    scene_id: str
    width: int  # cells
    depth: int
    rooms: tuple[Room3D, ...]
    doors: tuple[Door, ...]
    objects: tuple[tuple[float, float, int, float], ...] = ()  # (x, z metres, category, direction)
    furniture: tuple[tuple[float, float, int, float], ...] = ()  # (x, z metres, furniture kind, direction)

    @property
    def categories(self) -> tuple[int, ...]:
        return tuple(sorted({c for _, _, c, _ in self.objects}))


def _door_columns(lo: int, hi: int, half: float) -> range:
    """Cells c whose centre can hold a doorway of half-width ``half`` (cells) inside the shared wall
    [lo, hi), at least one cell from the walls that meet it."""
    first = max(lo + 1, math.ceil(lo + half - 0.5))
    last = min(hi - 2, math.floor(hi - half - 0.5))
    return range(first, last + 1)


def generate_layout(rng: np.random.Generator, cfg: House3DConfig, step: float) -> tuple | None:
    """Rooms (by binary space partition) and one doorway per dividing wall, or None when a wall has
    no place for a doorway (the caller draws again)."""
    regions = [(0, 0, cfg.width, cfg.depth)]
    walls = []  # (vertical, line, lo, hi): a dividing wall and its extent along the other axis
    while len(regions) < cfg.max_rooms:
        splittable = [r for r in regions if max(r[2] - r[0], r[3] - r[1]) >= 2 * cfg.min_room]
        if not splittable:
            break
        r = splittable[int(rng.integers(len(splittable)))]
        x0, z0, x1, z1 = r
        w, d = x1 - x0, z1 - z0
        vertical = w > d or (w == d and rng.random() < 0.5)
        side = w if vertical else d
        cut = int(rng.integers(cfg.min_room, side - cfg.min_room + 1))
        regions.remove(r)
        if vertical:
            regions += [(x0, z0, x0 + cut, z1), (x0 + cut, z0, x1, z1)]
            walls.append((True, x0 + cut, z0, z1))
        else:
            regions += [(x0, z0, x1, z0 + cut), (x0, z0 + cut, x1, z1)]
            walls.append((False, z0 + cut, x0, x1))
    regions.sort()
    half = cfg.door_width / 2 / step
    doors = []
    for vertical, line, lo, hi in walls:
        options = []
        for a, ra in enumerate(regions):
            for b, rb in enumerate(regions):
                if vertical and ra[2] == line and rb[0] == line:
                    o_lo, o_hi = max(ra[1], rb[1], lo), min(ra[3], rb[3], hi)
                elif not vertical and ra[3] == line and rb[1] == line:
                    o_lo, o_hi = max(ra[0], rb[0], lo), min(ra[2], rb[2], hi)
                else:
                    continue
                options += [(a, b, c) for c in _door_columns(o_lo, o_hi, half)]
        if not options:
            return None
        a, b, c = options[int(rng.integers(len(options)))]
        doors.append(Door(a, b, vertical, line, c + 0.5))
    rooms = tuple(
        Room3D(
            x0,
            z0,
            x1,
            z1,
            WALL_TEXTURES[int(rng.integers(len(WALL_TEXTURES)))],
            FLOOR_TEXTURES[int(rng.integers(len(FLOOR_TEXTURES)))],
            CEILING_TEXTURES[int(rng.integers(len(CEILING_TEXTURES)))],
        )
        for x0, z0, x1, z1 in regions
    )
    return rooms, tuple(doors)


__all__ = ["CEILING_TEXTURES", "Door", "FLOOR_TEXTURES", "House", "Room3D", "WALL_TEXTURES", "generate_layout"]
