"""Procedurally generated single rooms for rearrangement, and their splits.

A scene id is ``"<split>-<i>"`` with split in ``train``, ``val``, ``test``; the room is a pure
function of (``RoomConfig``, split, i), like iTHOR's single-room floor plans. A scene fixes:

* the walls and the **furniture**: yellow MiniGrid walls, 1x1 to 2x2 blocks, never cutting the
  free floor in two;
* the **openables**: MiniGrid doors standing against the outer wall as cabinets (the door's
  symbolic state channel shows open 0 / closed 1). They always block movement, open or closed:
  they are furniture with a door, not passages;
* the **kinds** of its pickupable objects: distinct (type, colour) pairs of MiniGrid ball, key and
  box (a box here is an object to carry, not a container), so an object is identified by what it
  looks like, in the current view and in the goal view alike.

Where the pickupables stand, and the openness of the openables, is the episode's (``episodes.py``).
The ``train`` scenes divide into ``train-agent`` (first 75%) and ``train-ask`` (last 25%).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ask4help.config import RearrangementSplitConfig, RoomConfig
from ask4help.envs.grids import connected
from ask4help.envs.splits import SPLIT_CODE as _SPLIT_CODE
from ask4help.envs.splits import SPLITS  # noqa: F401  (the task modules read it here)
from ask4help.envs.splits import parse_scene_id as parse_ids
from ask4help.envs.splits import split_scene_ids as scene_ids_of

FURNITURE_COLOUR = "yellow"
PICKUP_TYPES = ("ball", "key", "box")
COLOURS = ("red", "green", "blue", "purple", "yellow", "grey")
NUM_KINDS = len(PICKUP_TYPES) * len(COLOURS)  # the held-object observation: 0 none, 1 + kind
OPENABLE_COLOURS = ("red", "green", "blue", "purple", "yellow", "grey")


@dataclass(frozen=True)
class RoomScene:
    scene_id: str
    size: int
    walls: np.ndarray  # (size, size) bool, indexed [x, y]: outer walls and furniture
    furniture: tuple[tuple[int, int], ...]
    openables: tuple[tuple[int, int, str], ...]  # (x, y, colour)
    kinds: tuple[int, ...]  # the pickupables' kinds: type index * len(COLOURS) + colour index

    def kind_name(self, k: int) -> str:
        return f"{COLOURS[k % len(COLOURS)]} {PICKUP_TYPES[k // len(COLOURS)]}"


def split_scene_ids(split: str, splits: RearrangementSplitConfig = RearrangementSplitConfig()) -> list[str]:
    """Scene ids of a split, e.g. ``split_scene_ids("val") == ["val-0", ..., "val-14"]``."""
    return scene_ids_of(split, splits)


def parse_scene_id(scene_id: str, splits: RearrangementSplitConfig = RearrangementSplitConfig()) -> tuple[str, int]:
    return parse_ids(scene_id, splits)


@lru_cache(maxsize=512)
def load_scene(
    scene_id: str, cfg: RoomConfig = RoomConfig(), splits: RearrangementSplitConfig = RearrangementSplitConfig()
) -> RoomScene:
    """The scene with this id: the same room every time."""
    split, idx = parse_scene_id(scene_id, splits)
    rng = np.random.default_rng([cfg.layout_seed, _SPLIT_CODE[split], idx, 12])
    for _ in range(1000):
        scene = _try_generate(scene_id, cfg, rng)
        if scene is not None:
            return scene
    raise RuntimeError(f"could not generate scene {scene_id} with {cfg}")  # pragma: no cover


def _try_generate(scene_id: str, cfg: RoomConfig, rng: np.random.Generator) -> RoomScene | None:
    s = cfg.size
    walls = np.zeros((s, s), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    furniture: list[tuple[int, int]] = []
    lo, hi = cfg.furniture
    for _ in range(int(rng.integers(lo, hi + 1))):
        fw, fh = [(1, 1), (1, 2), (2, 1), (2, 2)][rng.integers(4)]
        if fw > s - 4 or fh > s - 4:
            continue
        fx = 2 + int(rng.integers(s - 3 - fw))  # keep a free ring along the outer wall
        fy = 2 + int(rng.integers(s - 3 - fh))
        cells = [(fx + i, fy + j) for i in range(fw) for j in range(fh)]
        if any(walls[c] for c in cells):
            continue
        for c in cells:
            walls[c] = True
        if connected(~walls):
            furniture += cells
        else:
            for c in cells:
                walls[c] = False
    # openables against the outer wall (cabinets), each with a free cell in front of it
    blocked = walls.copy()
    openables: list[tuple[int, int, str]] = []
    colours = rng.permutation(len(OPENABLE_COLOURS))
    border = [(x, y) for x in range(1, s - 1) for y in range(1, s - 1) if x in (1, s - 2) or y in (1, s - 2)]
    for k in range(cfg.openables):
        for _ in range(100):
            x, y = border[rng.integers(len(border))]
            if blocked[x, y]:
                continue
            blocked[x, y] = True
            if connected(~blocked):
                openables.append((x, y, OPENABLE_COLOURS[colours[k % len(colours)]]))
                break
            blocked[x, y] = False
        else:
            return None
    kinds = tuple(int(k) for k in rng.choice(NUM_KINDS, size=cfg.pickupables, replace=False))
    if int((~blocked).sum()) < 2 * cfg.pickupables + 4:  # room to place and to shuffle every object
        return None
    return RoomScene(scene_id, s, walls, tuple(furniture), tuple(openables), kinds)
