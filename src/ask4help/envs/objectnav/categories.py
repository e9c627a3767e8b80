"""Target object categories: MiniGrid object type x colour, like RoboTHOR's 12 target types."""

from __future__ import annotations

from minigrid.core.world_object import Ball, Box, Key, WorldObj

from ask4help.errors import UnknownChoiceError

OBJECT_TYPES = ("ball", "key", "box")
COLOURS = ("red", "green", "blue", "purple")
CATEGORIES: tuple[str, ...] = tuple(f"{c} {t}" for t in OBJECT_TYPES for c in COLOURS)
NUM_CATEGORIES = len(CATEGORIES)

_CLASSES = {"ball": Ball, "key": Key, "box": Box}


def category_index(name_or_index: str | int) -> int:
    """Index of a category given its name ("red ball") or index; raises a clear error otherwise."""
    if isinstance(name_or_index, int) or (isinstance(name_or_index, str) and name_or_index.isdigit()):
        i = int(name_or_index)
        if 0 <= i < NUM_CATEGORIES:
            return i
    elif name_or_index in CATEGORIES:
        return CATEGORIES.index(name_or_index)
    raise UnknownChoiceError("category", name_or_index, CATEGORIES)


def make_object(category: int) -> WorldObj:
    colour, obj_type = CATEGORIES[category].split(" ")
    return _CLASSES[obj_type](colour)


def category_of(obj: WorldObj | None) -> int | None:
    """Category index of a world object, or None for walls, floor and empty cells."""
    if obj is None or obj.type not in _CLASSES:
        return None
    return CATEGORIES.index(f"{obj.color} {obj.type}")
