"""Target categories (MiniWorld mesh x colour, 12 as RoboTHOR's and our ObjectNav's) and the
furniture meshes that stand in the rooms as obstacles."""

from __future__ import annotations

from ask4help.envs.categories import index_in
from ask4help.envs.objectnav3d.gl import entity

SHAPES = ("ball", "key", "box")
COLOURS = ("red", "green", "blue", "purple")
CATEGORIES: tuple[str, ...] = tuple(f"{c} {s}" for s in SHAPES for c in COLOURS)
NUM_CATEGORIES = len(CATEGORIES)
# metres; MiniWorld's collision radius grows with the height (a key is long: 0.43 m at 0.35 m, its
# MiniWorld default), and every object must leave the cells 0.79 m from it free (the nearest success
# positions, README)
OBJECT_HEIGHTS = {"ball": 0.5, "key": 0.35, "box": 0.5}

# (mesh, height in metres): MiniWorld's furniture-like meshes, static obstacles, never targets
FURNITURE = (("office_desk", 0.8), ("office_chair", 0.9), ("barrel", 0.9), ("cone", 0.6))


def category_index(name_or_index: str | int) -> int:
    """Index of a category given its name ("red ball") or index; a clear error otherwise."""
    return index_in(CATEGORIES, name_or_index)


class StaticBox(entity.Box):
    """MiniWorld's coloured box, static (it never moves here, so it is drawn into the scene's display list)."""

    @property
    def is_static(self):
        return True


def make_target(category: int) -> entity.Entity:
    """The MiniWorld entity of a target category."""
    colour, shape = CATEGORIES[category].split(" ")
    if shape == "box":
        return StaticBox(colour, OBJECT_HEIGHTS[shape])
    return entity.MeshEnt(f"{shape}_{colour}", OBJECT_HEIGHTS[shape], static=True)


def make_furniture(kind: int) -> entity.Entity:
    mesh, height = FURNITURE[kind]
    return entity.MeshEnt(mesh, height, static=True)
