"""The rearrangement gymnasium environment: 1-phase room rearrangement (THOR's RoomR) on MiniGrid.

* Actions: 0 RotateLeft, 1 RotateRight, 2 MoveAhead, 3 PickUp, 4 OpenClose, 5 Drop, 6 Done.
  OpenClose toggles the openable the agent faces (THOR 2022 has one Open action per type that only
  acts on an object whose openness is wrong: with one openable in reach the two are the same; a
  toggle also lets the agent *break* a correct one, which FS then counts). PickUp takes the object
  the agent faces with empty hands; Drop snaps (see ``rules.py``). An action that cannot act
  (a move into an obstacle, a PickUp facing nothing) does nothing and costs its step.
* Observation (a Dict of numpy values, no text): ``"image"`` (V, V, 3) uint8, MiniGrid's symbolic
  egocentric view with occlusion of the current room (the held object shows at the agent's cell,
  as MiniGrid draws it); ``"goal_image"``: the same view of the goal (walkthrough) room from the
  same pose, hands empty; ``"direction"``: heading 0..3; ``"held"``: 0 hands empty, else 1 + the
  held object's kind (type x colour, ``scenes.NUM_KINDS`` kinds).
* The episode ends only on Done (terminated) or after ``max_steps`` actions (truncated), as in
  THOR (``REQUIRE_DONE_ACTION``).
* Reward (THOR's ``_judge``): each step the drop of the total energy, and on the last step minus
  the energy that remains.

At episode end ``info["episode_metrics"]`` holds ``success``, ``fixed_strict``, ``misplaced``,
``energy`` (``rules.episode_metrics``), ``episode_length``, and ``spl`` / ``dist_to_target`` as
NaN: a rearrangement has no single shortest path (ordering the objects is a travelling-salesman
problem), and the remaining work is what ``energy`` and ``misplaced`` already say.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from gymnasium import spaces
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Ball, Box, Door, Key, Wall
from minigrid.minigrid_env import MiniGridEnv

from ask4help.config import RearrangementConfig
from ask4help.envs.episodic import EpisodicWorld, init_minigrid
from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.episodes import Episode, sample_episode, scene_for
from ask4help.envs.rearrangement.scenes import (
    COLOURS,
    FURNITURE_COLOUR,
    NUM_KINDS,
    PICKUP_TYPES,
    RoomScene,
    split_scene_ids,
)
from ask4help.errors import Ask4HelpError, UnknownChoiceError

ROTATE_LEFT, ROTATE_RIGHT, MOVE_AHEAD, PICKUP, OPEN_CLOSE, DROP, DONE = range(7)
NUM_ACTIONS = 7
_MAKE = {"ball": Ball, "key": Key, "box": Box}
EMPTY, WALL, OPENABLE, PICKUPABLE = 0, 1, 2, 3


def make_pickupable(kind: int):
    return _MAKE[PICKUP_TYPES[kind // len(COLOURS)]](COLOURS[kind % len(COLOURS)])


def as_episode(episode: Any) -> Episode:
    """An :class:`Episode`, also from its JSON dict form."""
    if isinstance(episode, Episode):
        return episode
    if isinstance(episode, dict):
        try:
            e = dict(episode)
            for k in ("start_cells", "goal_cells"):
                e[k] = tuple(tuple(int(v) for v in c) for c in e[k])
            for k in ("start_open", "goal_open"):
                e[k] = tuple(bool(v) for v in e[k])
            return Episode(**e)
        except (KeyError, TypeError, ValueError) as err:
            raise Ask4HelpError(f"not a rearrangement episode: {err}") from None
    raise Ask4HelpError(f"not a rearrangement episode: {type(episode).__name__}")


class RearrangementEnv(EpisodicWorld, MiniGridEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    action_names = ("RotateLeft", "RotateRight", "MoveAhead", "PickUp", "OpenClose", "Drop", "Done")
    human_keys = {
        "a": 0,
        "arrowleft": 0,
        "d": 1,
        "arrowright": 1,
        "w": 2,
        "arrowup": 2,
        "p": 3,
        "o": 4,
        "l": 5,
        "e": 6,
    }

    def __init__(
        self,
        split: str = "train-agent",
        config: RearrangementConfig | None = None,
        episodes: Sequence[Episode] | None = None,
        render_mode: str | None = None,
        tile_size: int = 32,
    ):
        self._init_source(split, config or RearrangementConfig(), episodes, split_scene_ids)
        mission = MissionSpace(mission_func=lambda: "put the room back as it was")
        view = init_minigrid(self, mission, self.cfg.room.size, render_mode, tile_size)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = spaces.Dict(
            {
                "image": view,
                "goal_image": spaces.Box(0, 255, view.shape, dtype=np.uint8),
                "direction": spaces.Discrete(4),
                "held": spaces.Discrete(NUM_KINDS + 1),
            }
        )
        self.episode: Episode | None = None
        self.scene: RoomScene | None = None

    # ------------------------------------------------------------------ gymnasium API
    _episode_from = staticmethod(as_episode)
    _sampler = staticmethod(sample_episode)

    def step(self, action):
        if not self.action_space.contains(action):
            raise UnknownChoiceError("action", action, range(NUM_ACTIONS))
        action = int(action)
        self.step_count += 1
        before = self.total_energy()
        self._act(action)
        after = self.total_energy()
        reward = before - after
        terminated = action == DONE
        truncated = not terminated and self.step_count >= self.max_steps
        info = self._info()
        if terminated or truncated:
            reward -= after
            info["episode_metrics"] = self.episode_metrics()
        return self._step_obs(), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ rules
    def _act(self, action: int) -> None:
        x, y = self.agent_pos
        d = self.agent_dir
        fx, fy = rules.front(x, y, d)
        if action == ROTATE_LEFT:
            self.agent_dir = (d - 1) % 4
        elif action == ROTATE_RIGHT:
            self.agent_dir = (d + 1) % 4
        elif action == MOVE_AHEAD:
            if self.cell_kind[fx, fy] == EMPTY:
                self.agent_pos = (fx, fy)
        elif action == PICKUP:
            if self.held < 0 and self.cell_kind[fx, fy] == PICKUPABLE:
                j = int(self.cell_index[fx, fy])
                self._lift(j)
                self.held = j
        elif action == OPEN_CLOSE:
            if self.cell_kind[fx, fy] == OPENABLE:
                j = int(self.cell_index[fx, fy])
                self.open[j] = not self.open[j]
                self._openable_objs[j].is_open = bool(self.open[j])
        elif action == DROP:
            cell = self.drop_cell(x, y, d)
            if cell is not None:
                self._put(self.held, cell)
                self.held = -1

    def drop_cell(self, x: int, y: int, d: int, held: int | None = None) -> tuple[int, int] | None:
        """Where a Drop from pose (x, y, d) puts the held object (None: nothing happens)."""
        held = self.held if held is None else held
        if held < 0:
            return None
        goal = self.goal_cells[held]
        snap = rules.snap_cells(x, y, d)
        if goal in snap and self.cell_kind[goal] == EMPTY:
            return goal
        if self.cell_kind[snap[0]] == EMPTY:
            return snap[0]
        return None

    def _lift(self, j: int) -> None:
        c = tuple(self.cells[j])
        self.grid.set(*c, None)
        self.cell_kind[c] = EMPTY
        self.cell_index[c] = -1
        self.cells[j] = (-1, -1)
        self.carrying = self._pickup_objs[j]

    def _put(self, j: int, cell: tuple[int, int]) -> None:
        self.cells[j] = cell
        self.grid.set(*cell, self._pickup_objs[j])
        self.cell_kind[cell] = PICKUPABLE
        self.cell_index[cell] = j
        if self.held == j:
            self.carrying = None

    # ------------------------------------------------------------------ task state
    def _start(self, episode: Episode, cells=None, openness=None, held: int = -1, pose=None, step_count: int = 0):
        """Build the room of ``episode``: at its start, or (for ``set_state``) as given."""
        self.episode = episode
        self.scene = scene = scene_for(episode.scene_id, self.cfg)
        self.goal_cells = tuple(tuple(c) for c in episode.goal_cells)
        self.goal_open = np.array(episode.goal_open, dtype=bool)
        self.cells = np.array(cells if cells is not None else episode.start_cells, dtype=np.int64).reshape(-1, 2)
        self.open = np.array(openness if openness is not None else episode.start_open, dtype=bool)
        self.held = int(held)
        self.step_count = int(step_count)
        self.mission = "put the room back as it was"
        s = scene.size
        self.cell_kind = np.where(scene.walls, WALL, EMPTY).astype(np.int8)
        self.cell_index = np.full((s, s), -1, dtype=np.int64)
        self.grid, self.goal_grid = Grid(s, s), Grid(s, s)
        furniture = set(scene.furniture)
        for x, y in np.argwhere(scene.walls):
            colour = FURNITURE_COLOUR if (int(x), int(y)) in furniture else "grey"
            self.grid.set(int(x), int(y), Wall(colour))
            self.goal_grid.set(int(x), int(y), Wall(colour))
        self._openable_objs = []
        for j, (x, y, colour) in enumerate(scene.openables):
            door = Door(colour, is_open=bool(self.open[j]))
            self._openable_objs.append(door)
            self.grid.set(x, y, door)
            self.goal_grid.set(x, y, Door(colour, is_open=bool(self.goal_open[j])))
            self.cell_kind[x, y] = OPENABLE
            self.cell_index[x, y] = j
        self._pickup_objs = [make_pickupable(k) for k in scene.kinds]
        for j, kind in enumerate(scene.kinds):
            self.goal_grid.set(*self.goal_cells[j], make_pickupable(kind))
            if j != self.held:
                self._put(j, tuple(int(v) for v in self.cells[j]))
        self.carrying = self._pickup_objs[self.held] if self.held >= 0 else None
        if self.held >= 0:
            self.cells[self.held] = (-1, -1)
        x, y, d = pose if pose is not None else (episode.x, episode.y, episode.direction)
        self.agent_pos, self.agent_dir = (int(x), int(y)), int(d)
        if pose is None:
            self.start_energies = self.energies()

    def energies(self) -> np.ndarray:
        """Per-object energies now: the pickupables (scene order), then the openables."""
        pick = rules.pickup_energies(
            self.cells, np.array(self.goal_cells), self.held, self.agent_pos, self.cfg.energy_barrier
        )
        return np.concatenate([pick, rules.openable_energies(self.open, self.goal_open)])

    def total_energy(self) -> float:
        return float(self.energies().sum())

    def _view(self, grid: Grid, carrying) -> np.ndarray:
        real_grid, real_carrying = self.grid, self.carrying
        self.grid, self.carrying = grid, carrying
        try:
            view, vis = self.gen_obs_grid()
        finally:
            self.grid, self.carrying = real_grid, real_carrying
        return view.encode(vis)

    def _obs(self) -> dict:
        held = 0 if self.held < 0 else 1 + int(self.scene.kinds[self.held])
        return {
            "image": self._view(self.grid, self.carrying),
            "goal_image": self._view(self.goal_grid, None),
            "direction": np.int64(self.agent_dir),
            "held": np.int64(held),
        }

    def _info(self) -> dict:
        return {"episode_id": self.episode.episode_id, "scene_id": self.episode.scene_id}

    def episode_metrics(self) -> dict[str, float]:
        out = rules.episode_metrics(self.start_energies, self.energies())
        out.update(episode_length=float(self.step_count), spl=math.nan, dist_to_target=math.nan)
        return out

    def get_state(self) -> dict:
        """A JSON-able snapshot (episode, objects, pose, step count, RNG) for exact resume."""
        return {
            "episode": asdict(self.episode) if self.episode else None,
            "cells": self.cells.tolist() if self.episode else None,
            "open": [bool(v) for v in self.open] if self.episode else None,
            "held": self.held if self.episode else -1,
            "pose": [int(self.agent_pos[0]), int(self.agent_pos[1]), int(self.agent_dir)] if self.episode else None,
            "step_count": self.step_count,
            "start_energies": [float(v) for v in self.start_energies] if self.episode else None,
            **self._source_state(),
        }

    def set_state(self, state: dict) -> None:
        self._set_source_state(state)
        if state["episode"] is not None:
            episode = as_episode(state["episode"])
            self._start(episode, state["cells"], state["open"], state["held"], state["pose"], state["step_count"])
            self.start_energies = np.array(state["start_energies"], dtype=np.float64)

    # ------------------------------------------------------------------ rendering
    def render_topdown(self, tile_size: int | None = None) -> np.ndarray:
        """Top-down RGB image of the room (current state), the agent's view highlighted."""
        return self.get_full_render(True, tile_size or self.tile_size)

    def render_goal(self, tile_size: int | None = None) -> np.ndarray:
        """Top-down RGB image of the goal room."""
        real = self.grid, self.carrying
        self.grid, self.carrying = self.goal_grid, None
        try:
            return self.get_full_render(False, tile_size or self.tile_size)
        finally:
            self.grid, self.carrying = real

    def render_egocentric(self, tile_size: int | None = None) -> np.ndarray:
        """RGB image of what the agent sees of the current room."""
        return self.get_pov_render(tile_size or self.tile_size)

    def _gen_grid(self, width, height):  # MiniGrid's hook; our reset builds the room itself
        raise NotImplementedError("RearrangementEnv.reset builds the room from its episode")
