"""Scenes: seeded houses with their objects and furniture, their splits, and their pose graphs.

A scene id is ``"<split>-<i>"`` (``train-12``, ``val-3``); the house is a pure function of
(``ObjectNav3DConfig``, split, i). After the room layout (``houses.py``) the generator places
``furniture_per_room`` furniture meshes per room and ``categories_per_scene`` target objects of
distinct categories, each on a cell corner at least one metre (two cells) from its room's walls,
where MiniWorld's own ``intersect`` finds it clear of walls and entities (as ``place_entity``
checks). A placement is kept only if the free cells stay one 4-connected region; a house is kept
only if every object has a success pose. So every category present can be found from every start.

The ``train`` scenes divide into ``train-agent`` (first 75%, the frozen agent) and ``train-ask``
(last 25%, Ask4Help), as in the paper.

MiniWorld needs a GL context to load meshes and textures, so the generator builds each candidate in
a probe world (one per process and body config).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ask4help.config import Nav3DConfig, ObjectNav3DConfig, SplitConfig
from ask4help.envs.grids import connected
from ask4help.envs.objectnav3d.categories import FURNITURE, NUM_CATEGORIES, make_furniture, make_target
from ask4help.envs.objectnav3d.houses import House, generate_layout
from ask4help.envs.splits import SPLIT_CODE
from ask4help.envs.splits import parse_scene_id as parse_ids
from ask4help.envs.splits import split_scene_ids as scene_ids_of

_PROBES: dict = {}


def probe_world(nav: Nav3DConfig, house_cfg):
    """A world of this process used to build houses off-screen (for generation and pose graphs)."""
    key = (nav, house_cfg)
    if key not in _PROBES:
        from ask4help.envs.objectnav3d.world import HouseWorld

        _PROBES[key] = HouseWorld(nav, house_cfg)
    return _PROBES[key]


def split_scene_ids(split: str, splits: SplitConfig) -> list[str]:
    """Scene ids of a split, e.g. ``["val-0", ..., "val-14"]``."""
    return scene_ids_of(split, splits)


def parse_scene_id(scene_id: str, splits: SplitConfig) -> tuple[str, int]:
    return parse_ids(scene_id, splits)


def _blocked_by(world, ent, pos: np.ndarray) -> np.ndarray:
    """(W, D) cells whose centre an entity at ``pos`` blocks: MiniWorld's entity test in
    ``intersect`` (centre distance < the sum of the radii), for every cell at once."""
    house = world.house
    s = world.nav.step
    x = (np.arange(house.width) + 0.5) * s
    z = (np.arange(house.depth) + 0.5) * s
    d = np.hypot(x[:, None] - pos[0], z[None, :] - pos[2])
    return d < world.agent.radius + ent.radius


def _place(world, rng, room, ent, free: np.ndarray, cfg: ObjectNav3DConfig):
    """A cell corner of ``room`` for ``ent``, clear of walls and entities (MiniWorld's
    ``intersect``), that keeps the free cells connected: ``((x, z, direction), free cells after)``;
    ``ent`` is added to the world's entities. None after 20 tries."""
    s = cfg.nav.step
    margin = 2  # cells from the room's walls
    if room.x1 - room.x0 < 2 * margin or room.z1 - room.z0 < 2 * margin:
        return None
    for _ in range(20):
        a = int(rng.integers(room.x0 + margin, room.x1 - margin + 1))
        b = int(rng.integers(room.z0 + margin, room.z1 - margin + 1))
        d = float(rng.uniform(-np.pi, np.pi))
        pos = np.array([a * s, 0.0, b * s])
        if world.intersect(ent, pos, ent.radius):
            continue
        after = free & ~_blocked_by(world, ent, pos)
        if connected(after):
            ent.pos, ent.dir = pos, d
            world.entities.append(ent)
            return (a * s, b * s, d), after
    return None


def _try_generate(scene_id: str, cfg: ObjectNav3DConfig, rng: np.random.Generator) -> House | None:
    hc = cfg.house
    layout = generate_layout(rng, hc, cfg.nav.step)
    if layout is None:
        return None
    rooms, doors = layout
    world = probe_world(cfg.nav, hc)
    house = House(scene_id, hc.width, hc.depth, rooms, doors)
    world.build(house)
    free = world.free_lattice()
    if not connected(free):
        return None
    furniture = []
    lo, hi = hc.furniture_per_room
    for room in rooms:
        for _ in range(int(rng.integers(lo, hi + 1))):
            kind = int(rng.integers(len(FURNITURE)))
            placed = _place(world, rng, room, make_furniture(kind), free, cfg)
            if placed is not None:
                (x, z, d), free = placed
                furniture.append((x, z, kind, d))
    objects = []
    areas = np.array([r.area for r in rooms], dtype=float)
    for category in rng.choice(NUM_CATEGORIES, size=hc.categories_per_scene, replace=False):
        room = rooms[int(rng.choice(len(rooms), p=areas / areas.sum()))]
        placed = _place(world, rng, room, make_target(int(category)), free, cfg)
        if placed is None:
            return None
        (x, z, d), free = placed
        objects.append((x, z, int(category), d))
    # the world's entities are furniture then objects; a House lists objects first (see world.build)
    house = House(scene_id, hc.width, hc.depth, rooms, doors, tuple(objects), tuple(furniture))
    graph = pose_graph_of(world, house, cfg)
    assert np.array_equal(graph.free, free), "the free cells disagree with MiniWorld's intersect"
    if any(not graph.success[c].any() for c in house.categories):
        return None
    return house


def pose_graph_of(world, house: House, cfg: ObjectNav3DConfig):
    from ask4help.envs.objectnav3d.pose_graph import build_pose_graph
    from ask4help.envs.objectnav3d.world import horizontal_fov

    world.house = None  # force a rebuild: the probe's entities were placed by hand
    world.build(house)
    return build_pose_graph(world, cfg.nav, horizontal_fov(cfg.nav))


@lru_cache(maxsize=512)
def load_house(scene_id: str, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> House:
    """The house with this id: the same rooms, textures, objects and furniture every time."""
    split, idx = parse_scene_id(scene_id, cfg.splits)
    rng = np.random.default_rng([cfg.house.layout_seed, SPLIT_CODE[split], idx, 3])
    for _ in range(200):
        house = _try_generate(scene_id, cfg, rng)
        if house is not None:
            return house
    raise RuntimeError(f"could not generate scene {scene_id} with {cfg}")  # pragma: no cover


@lru_cache(maxsize=512)
def scene_graph(scene_id: str, cfg: ObjectNav3DConfig = ObjectNav3DConfig()):
    """The (cached) pose graph of a scene: free cells, next poses, success poses, distance fields."""
    house = load_house(scene_id, cfg)
    return pose_graph_of(probe_world(cfg.nav, cfg.house), house, cfg)


__all__ = ["load_house", "parse_scene_id", "probe_world", "scene_graph", "split_scene_ids"]
