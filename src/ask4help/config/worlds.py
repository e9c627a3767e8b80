"""The worlds' configs: ObjectNav's houses, 3D ObjectNav's houses, rearrangement's rooms."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated

from pydantic import Field

from ask4help.config.base import Finite, Fraction, NonNegInt, PosFloat, PosInt, Seed


# --------------------------------------------------------------------------- ObjectNav task
@dataclass(frozen=True)
class SceneConfig:
    """How the procedural multi-room houses are generated (see ``envs/objectnav/scenes.py``)."""

    size: Annotated[int, Field(ge=4)] = 11  # the house is size x size cells, outer walls included
    min_room: PosInt = 3  # smallest interior side of a room, in cells
    max_rooms: PosInt = 3
    furniture_per_room: tuple[NonNegInt, NonNegInt] = (0, 2)  # inclusive range of furniture blocks per room
    categories_per_scene: PosInt = 4  # object categories present: one target + distractors
    layout_seed: Seed = 2022  # scene "<split>-<i>" is generated from (layout_seed, split, i)


@dataclass(frozen=True)
class SceneSplits:
    """Scene splits, mirroring RoboTHOR: 60 train (45 train-agent + 15 train-ask), 15 val, 15 test,
    and 20 calib scenes that only calibration sees."""

    n_train: PosInt = 60
    ask_fraction: Fraction = 0.25  # the last 25% of train scenes are train-ask
    n_val: PosInt = 15
    n_test: PosInt = 15
    # unseen scenes for calibrate only (envs/splits.py): 20 x 20 = 400 calibration episodes (ObjectNav's
    # fixed list; rearrangement's calibrate draws its episodes there by seed)
    n_calib: PosInt = 20
    episodes_per_scene: PosInt = 20  # for the fixed val/test lists: 15 x 20 = 300 episodes each
    episode_seed: Seed = 7


@dataclass(frozen=True)
class SplitConfig(SceneSplits):
    """The ObjectNav worlds' splits (2D and 3D)."""

    min_start_distance: NonNegInt = 4  # start poses at least this many actions from any success pose


@dataclass(frozen=True)
class NavRewardConfig:
    """RoboTHOR-style reward for training agents."""

    success_reward: Finite = 10.0
    step_penalty: Finite = -0.01
    failed_end_penalty: Finite = 0.0
    # weight on the reduction of the shortest-path distance (in actions) to the nearest success pose
    shaping_weight: Finite = 0.25


@dataclass(frozen=True)
class ObjectNavConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    splits: SplitConfig = field(default_factory=SplitConfig)
    reward: NavRewardConfig = field(default_factory=NavRewardConfig)
    max_steps: PosInt = 150
    view_size: Annotated[int, Field(ge=3)] = 7  # MiniGrid's egocentric view (odd, >= 3)

    @classmethod
    def tiny(cls) -> ObjectNavConfig:
        """One 4x4 room, one target object, 30 steps (``objectnav-tiny``): PPO learns it in about a minute."""
        base = cls()
        scene = SceneConfig(size=6, max_rooms=1, furniture_per_room=(0, 0), categories_per_scene=1)
        return replace(base, scene=scene, max_steps=30, splits=replace(base.splits, min_start_distance=1))


# --------------------------------------------------------------------------- 3D ObjectNav task (MiniWorld)
@dataclass(frozen=True)
class House3DConfig:
    """How the procedural MiniWorld houses are generated (``envs/objectnav3d/houses.py``). Sizes are
    in lattice cells of ``Nav3DConfig.step`` metres; walls lie on cell boundaries, the agent's
    positions are cell centres, objects and furniture stand on cell corners."""

    width: Annotated[int, Field(ge=6)] = 16  # the house is width x depth cells (16 x 0.5 m = 8 m)
    depth: Annotated[int, Field(ge=6)] = 16
    min_room: Annotated[int, Field(ge=4)] = 6  # smallest room side, in cells (3 m)
    max_rooms: PosInt = 3
    furniture_per_room: tuple[NonNegInt, NonNegInt] = (0, 2)  # inclusive range of furniture meshes per room
    categories_per_scene: PosInt = 4  # target objects of distinct categories: one target + distractors
    door_width: PosFloat = 1.0  # metres, centred on a cell centre (the agent passes one lattice column)
    wall_height: PosFloat = 2.5  # metres
    layout_seed: Seed = 2022  # scene "<split>-<i>" is generated from (layout_seed, split, i)


@dataclass(frozen=True)
class Nav3DConfig:
    """The agent's body, camera and actions, and the success rule (``envs/objectnav3d/``). RotateLeft /
    RotateRight turn 90 degrees (not a setting: the pose graph's lattice needs it)."""

    step: PosFloat = 0.5  # MoveAhead, metres (the lattice spacing)
    agent_radius: PosFloat = 0.3  # MiniWorld's collision circle of the agent
    success_distance: PosFloat = 1.0  # metres from the agent to the target's centre (RoboTHOR: 1.0 m)
    frame_width: PosInt = 80  # the RGB observation (measured trade-off on one CPU core: README)
    frame_height: PosInt = 60
    fov_y: PosFloat = 73.74  # vertical field of view, degrees: 90 degrees horizontal at 4:3
    camera_height: PosFloat = 0.8  # metres (MiniWorld's default is 1.5; lower sees the floor objects close up)
    map_size: PosInt = 320  # render(): the top-down map for people, pixels per side


@dataclass(frozen=True)
class ObjectNav3DConfig:
    house: House3DConfig = field(default_factory=House3DConfig)
    nav: Nav3DConfig = field(default_factory=Nav3DConfig)
    splits: SplitConfig = field(default_factory=lambda: SplitConfig(episode_seed=13, min_start_distance=4))
    reward: NavRewardConfig = field(default_factory=NavRewardConfig)
    max_steps: PosInt = 150

    @classmethod
    def tiny(cls) -> ObjectNav3DConfig:
        """One empty 3 m x 3 m room with one target object, 40 steps, a few scenes (``objectnav3d-tiny``)."""
        house = House3DConfig(
            width=6, depth=6, min_room=6, max_rooms=1, furniture_per_room=(0, 0), categories_per_scene=1
        )
        splits = SplitConfig(
            n_train=8, n_val=2, n_test=2, n_calib=2, episodes_per_scene=5, episode_seed=13, min_start_distance=2
        )
        return replace(cls(), house=house, splits=splits, max_steps=40)


# --------------------------------------------------------------------------- rearrangement task
@dataclass(frozen=True)
class RoomConfig:
    """How the single-room rearrangement scenes are generated (see ``envs/rearrangement/scenes.py``)."""

    size: Annotated[int, Field(ge=5)] = 9  # the room is size x size cells, outer walls included
    furniture: tuple[NonNegInt, NonNegInt] = (2, 4)  # inclusive range of furniture blocks (1x1 to 2x2)
    pickupables: PosInt = 6  # pickupable objects per scene, distinct (type, colour)
    openables: NonNegInt = 2  # openable containers per scene (MiniGrid doors standing as cabinets)
    layout_seed: Seed = 2022  # scene "<split>-<i>" is generated from (layout_seed, split, i)


@dataclass(frozen=True)
class RearrangementSplitConfig(SceneSplits):
    """The rearrangement rooms' splits: ObjectNav's counts, its own episode seed."""

    episode_seed: Seed = 11


@dataclass(frozen=True)
class RearrangementConfig:
    room: RoomConfig = field(default_factory=RoomConfig)
    splits: RearrangementSplitConfig = field(default_factory=RearrangementSplitConfig)
    max_steps: PosInt = 200  # the episode ends on Done or after this many actions (THOR: 500)
    view_size: Annotated[int, Field(ge=3)] = 7  # MiniGrid's egocentric view (odd, >= 3)
    max_changed: PosInt = 5  # objects differing from the goal per episode: 1..max_changed (THOR: 1..5)
    # energy of a misplaced pickupable: 0.5 + 0.5 * min(d / barrier, 1), d the L1 cell distance to its goal
    energy_barrier: PosFloat = 4.0

    @classmethod
    def tiny(cls) -> RearrangementConfig:
        """One empty 4x4 room, two pickupables and one openable, one change per episode, 60 steps
        (``rearrangement-tiny``)."""
        return replace(
            cls(), room=RoomConfig(size=6, furniture=(0, 0), pickupables=2, openables=1), max_steps=60, max_changed=1
        )
