"""Target object categories: MiniGrid object type x colour, like RoboTHOR's 12 target types."""

from __future__ import annotations

from minigrid.core.world_object import Ball, Box, Key, WorldObj

from ask4help.envs.categories import index_in

OBJECT_TYPES = ("ball", "key", "box")
COLOURS = ("red", "green", "blue", "purple")
CATEGORIES: tuple[str, ...] = tuple(f"{c} {t}" for t in OBJECT_TYPES for c in COLOURS)
NUM_CATEGORIES = len(CATEGORIES)

_CLASSES = {"ball": Ball, "key": Key, "box": Box}


def category_index(name_or_index: str | int) -> int:
    """Index of a category given its name ("red ball") or index; a clear error otherwise."""
    return index_in(CATEGORIES, name_or_index)


def make_object(category: int) -> WorldObj:
    colour, obj_type = CATEGORIES[category].split(" ")
    return _CLASSES[obj_type](colour)


def category_of(obj: WorldObj | None) -> int | None:
    """Category index of a world object, or None for walls, floor and empty cells."""
    if obj is None or obj.type not in _CLASSES:
        return None
    return CATEGORIES.index(f"{obj.color} {obj.type}")
