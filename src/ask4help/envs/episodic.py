"""What every built-in world shares: which episode a reset starts, and the pose-lattice step.

Each world is a gymnasium env on its own engine (ObjectNav and rearrangement on MiniGrid's
``MiniGridEnv``, 3D ObjectNav on MiniWorld); these mixins go before that base class and give the
worlds one episode choice and one navigation step, MiniGrid's way: one base, one hook per env.

:class:`EpisodicWorld` (every world): a reset plays ``options["episode"]`` when given, else the
next of the env's fixed ``episodes`` (from the first after a seeded reset: same seed, same
sequence), else a fresh episode of one of the split's scenes drawn from ``np_random``, and
``_start``s it. Hooks: ``_episode_from(raw)`` (an episode given in options, as the world's
``Episode``), ``_sampler(scene_id, rng, cfg)`` (the world's episode sampler) and ``_start``.
``_source_state()`` / ``_set_source_state(state)`` are the part of
``get_state`` / ``set_state`` this choice owns (the cursor in the list and the RNG).

:class:`PoseLatticeNav` (ObjectNav, 3D ObjectNav): ``step`` on a pose lattice (MoveAhead,
RotateLeft, RotateRight, End), the episode metrics (success, SPL, length, distance to the target)
and ``get_state``, and ``observations_off()`` (steps that keep the last observation, for the
oracle's takeovers); hook: ``_poses``, the episode's pose tables (``next_pose``, ``is_success``),
and the world's ``_set_pose``, ``_obs``, ``_info``, ``distance_to_target`` and ``set_state``.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ask4help.envs.metrics import spl
from ask4help.errors import UnknownChoiceError

END = 3  # the End action of the pose-lattice worlds (MoveAhead 0, RotateLeft 1, RotateRight 2)


class EpisodicWorld:
    """The episode source of a world (see the module docstring); ``episodes``, ``scene_ids`` and
    ``_cursor`` are set by the world's ``__init__``."""

    episodes: list | None
    scene_ids: list[str]
    _cursor: int
    _held_obs = None  # while observations_off() holds: the observation every step returns

    @contextmanager
    def observations_off(self):
        """Steps inside return the observation of the moment this began instead of making a new one
        (the rest of a step is the same): for callers that read the state, not the view, such as the
        oracle's expert takeovers (3D ObjectNav renders a frame per observation, rearrangement makes
        two MiniGrid views)."""
        self._held_obs = self._obs()
        try:
            yield
        finally:
            self._held_obs = None

    def _step_obs(self):
        """A step's observation: a new one, or the one ``observations_off()`` holds."""
        return self._obs() if self._held_obs is None else self._held_obs

    def _init_source(self, split: str, cfg: Any, episodes, scene_ids_of) -> None:
        """The world's config, its split (validated: ``scene_ids_of(split, cfg.splits)``) and fixed
        ``episodes`` (None: drawn), before the engine's own ``__init__``."""
        self.cfg = cfg
        self.split = split
        self.scene_ids = scene_ids_of(split, cfg.splits)  # validates the split name
        self.episodes = list(episodes) if episodes is not None else None
        self._cursor = 0

    def _next_episode(self, seed: int | None, options: dict[str, Any] | None) -> Any:
        """The episode a ``reset(seed=seed, options=options)`` starts (seeds ``np_random`` first)."""
        gym.Env.reset(self, seed=seed)
        options = options or {}
        if seed is not None:
            self._cursor = 0  # same seed, same episode sequence
        if "episode" in options:
            return self._episode_from(options["episode"])
        if self.episodes is not None:
            episode = self.episodes[self._cursor % len(self.episodes)]
            self._cursor += 1
            return episode
        scene_id = self.scene_ids[int(self.np_random.integers(len(self.scene_ids)))]
        return self._sample_episode(scene_id)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._start(self._next_episode(seed, options))
        return self._obs(), self._info()

    def _episode_from(self, raw: Any) -> Any:
        return raw

    def _sample_episode(self, scene_id: str) -> Any:
        return self._sampler(scene_id, self.np_random, self.cfg)

    def _source_state(self) -> dict:
        return {"cursor": self._cursor, "rng": self.np_random.bit_generator.state}

    def _set_source_state(self, state: dict) -> None:
        self.np_random.bit_generator.state = state["rng"]
        self._cursor = state["cursor"]


def init_minigrid(env, mission_space, grid_size: int, render_mode: str | None, tile_size: int) -> spaces.Box:
    """``MiniGridEnv.__init__`` of a 2D world (``env.cfg``'s step limit and view size, walls opaque);
    returns the space of its egocentric view (V x V x 3 symbolic cells)."""
    from minigrid.minigrid_env import MiniGridEnv

    MiniGridEnv.__init__(
        env,
        mission_space=mission_space,
        grid_size=grid_size,
        max_steps=env.cfg.max_steps,
        see_through_walls=False,
        agent_view_size=env.cfg.view_size,
        render_mode=render_mode,
        tile_size=tile_size,
    )
    v = env.cfg.view_size
    return spaces.Box(0, 255, (v, v, 3), dtype=np.uint8)


class PoseLatticeNav(EpisodicWorld):
    """``step`` of the pose-lattice ObjectNav worlds (see the module docstring)."""

    # the names of the actions, and the keys a person answers a help request with
    # (``ask4help human serve``: W / ArrowUp, A / ArrowLeft, D / ArrowRight, E; keys in lower case)
    action_names = ("MoveAhead", "RotateLeft", "RotateRight", "End")
    human_keys = {"w": 0, "arrowup": 0, "a": 1, "arrowleft": 1, "d": 2, "arrowright": 2, "e": 3}

    @property
    def _poses(self):
        raise NotImplementedError

    def step(self, action):
        if not self.action_space.contains(action):
            raise UnknownChoiceError("action", action, range(self.action_space.n))
        action = int(action)
        self.step_count += 1
        r = self.cfg.reward
        reward = r.step_penalty
        terminated = action == END
        if terminated:
            self.success = bool(self._poses.is_success(self.pose_index, self.episode.category))
            reward += r.success_reward if self.success else r.failed_end_penalty
        else:
            before = self._dist[self.pose_index]
            self._set_pose(int(self._poses.next_pose[self.pose_index, action]))
            reward += r.shaping_weight * float(before - self._dist[self.pose_index])
        truncated = not terminated and self.step_count >= self.max_steps
        info = self._info()
        if terminated or truncated:
            info["episode_metrics"] = self.episode_metrics()
        return self._step_obs(), float(reward), terminated, truncated, info

    def episode_metrics(self) -> dict[str, float]:
        return {
            "success": float(self.success),
            "spl": spl(self.success, self.episode.shortest_path_length, self.step_count),
            "episode_length": float(self.step_count),
            "dist_to_target": float(self.distance_to_target),
        }

    def get_state(self) -> dict:
        """A JSON-able snapshot (episode, pose, step count, RNG) for exact resume."""
        return {
            "episode": asdict(self.episode) if self.episode else None,
            "pose_index": self.pose_index,
            "step_count": self.step_count,
            "success": self.success,
            **self._source_state(),
        }


__all__ = ["END", "EpisodicWorld", "PoseLatticeNav"]
