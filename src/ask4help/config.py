"""Typed configs for the whole project, with every default in this one file.

Each run writes the config it used (``dataclasses.asdict``) next to its checkpoint, and every
checkpoint carries it, so a run can be rebuilt from its files alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")


# --------------------------------------------------------------------------- ObjectNav task
@dataclass(frozen=True)
class SceneConfig:
    """How the procedural multi-room houses are generated (see ``envs/objectnav/scenes.py``)."""

    size: int = 15  # the house is size x size cells, outer walls included
    min_room: int = 3  # smallest interior side of a room, in cells
    max_rooms: int = 4
    furniture_per_room: tuple[int, int] = (0, 2)  # inclusive range of furniture blocks per room
    categories_per_scene: int = 6  # object categories present: one target + distractors
    layout_seed: int = 2022  # scene "<split>-<i>" is generated from (layout_seed, split, i)


@dataclass(frozen=True)
class SplitConfig:
    """Scene splits, mirroring RoboTHOR: 60 train (45 train-agent + 15 train-ask), 15 val, 15 test."""

    n_train: int = 60
    ask_fraction: float = 0.25  # the last 25% of train scenes are train-ask
    n_val: int = 15
    n_test: int = 15
    episodes_per_scene: int = 20  # for the fixed val/test lists: 15 x 20 = 300 episodes each
    episode_seed: int = 7
    min_start_distance: int = 4  # start poses at least this many actions from any success pose


@dataclass(frozen=True)
class NavRewardConfig:
    """RoboTHOR-style reward for training agents."""

    success_reward: float = 10.0
    step_penalty: float = -0.01
    failed_end_penalty: float = 0.0
    # weight on the reduction of the shortest-path distance (in actions) to the nearest success pose
    shaping_weight: float = 0.1


@dataclass(frozen=True)
class ObjectNavConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    splits: SplitConfig = field(default_factory=SplitConfig)
    reward: NavRewardConfig = field(default_factory=NavRewardConfig)
    max_steps: int = 200
    view_size: int = 7  # MiniGrid's egocentric view (odd, >= 3)


# --------------------------------------------------------------------------- helpers
def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls: type[T], data: dict) -> T:
    """Rebuild a (nested) config dataclass from ``to_dict`` output; unknown keys are an error."""
    kwargs = {}
    hints = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in data.items():
        if key not in hints:
            raise ValueError(f"unknown field {key!r} for {cls.__name__}")
        f = hints[key]
        ftype = f.type if not isinstance(f.type, str) else eval(f.type, globals())  # noqa: S307
        if dataclasses.is_dataclass(ftype) and isinstance(value, dict):
            value = from_dict(ftype, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


def config_hash(cfg: Any) -> str:
    """Short stable hash of a config, used to tag cached tables and versioned episode files."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]
