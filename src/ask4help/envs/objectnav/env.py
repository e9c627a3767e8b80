"""The ObjectNav gymnasium environment: our RoboTHOR ObjectNav on Farama MiniGrid.

* Actions: 0 MoveAhead, 1 RotateLeft, 2 RotateRight, 3 End. (RoboTHOR's LookUp/LookDown have no
  meaning in a top-down grid.)
* Observation: ``{"image": (V, V, 3) uint8`` MiniGrid symbolic egocentric view with occlusion,
  ``"direction"``: heading 0..3, ``"target"``: category index}``. ``render()`` (``rgb_array``) and
  :meth:`ObjectNavEnv.render_topdown` / :meth:`ObjectNavEnv.render_egocentric` give RGB images.
* Success: End while an object of the target category is within one cell (Chebyshev distance 1)
  and visible in the agent's view (in the view cone and not occluded).
* The episode ends on End (terminated) or after ``max_steps`` actions (truncated).
* Reward (for training agents): ``success_reward`` on success, ``step_penalty`` every step,
  ``failed_end_penalty`` on a wrong End, plus ``shaping_weight`` x the reduction of the
  shortest-path distance (in actions) to the nearest success pose.

At episode end ``info["episode_metrics"]`` holds success, spl, episode_length and
dist_to_target (actions still needed to reach a success pose).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from minigrid.core.mission import MissionSpace
from minigrid.minigrid_env import MiniGridEnv

from ask4help.config import ObjectNavConfig
from ask4help.envs.episodic import PoseLatticeNav, init_minigrid
from ask4help.envs.objectnav.categories import CATEGORIES, NUM_CATEGORIES
from ask4help.envs.objectnav.episodes import Episode, sample_episode, tables_for
from ask4help.envs.objectnav.pose_tables import PoseTables, compute_pose_tables
from ask4help.envs.objectnav.scenes import Scene, split_scene_ids

NUM_ACTIONS = 4


class ObjectNavEnv(PoseLatticeNav, MiniGridEnv):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        split: str = "train-agent",
        config: ObjectNavConfig | None = None,
        episodes: Sequence[Episode] | None = None,
        render_mode: str | None = None,
        tile_size: int = 32,
    ):
        self._init_source(split, config or ObjectNavConfig(), episodes, split_scene_ids)
        mission = MissionSpace(lambda category: f"find the {category}", ordered_placeholders=[list(CATEGORIES)])
        view = init_minigrid(self, mission, self.cfg.scene.size, render_mode, tile_size)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = spaces.Dict(
            {
                "image": view,
                "direction": spaces.Discrete(4),
                "target": spaces.Discrete(NUM_CATEGORIES),
            }
        )
        self.episode: Episode | None = None
        self.tables: PoseTables | None = None
        self.pose_index = -1

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        episode = self._next_episode(seed, options)
        scene: Scene | None = (options or {}).get("scene")
        tables = (
            compute_pose_tables(scene, self.cfg.view_size)
            if scene is not None
            else tables_for(episode.scene_id, self.cfg)
        )
        self._start(episode, tables)
        return self._obs(), self._info()

    _sampler = staticmethod(sample_episode)

    @property
    def _poses(self) -> PoseTables:
        return self.tables

    # ------------------------------------------------------------------ task state
    def _start(self, episode: Episode, tables: PoseTables) -> None:
        self.episode = episode
        self.tables = tables
        self.grid = tables.scene.grid
        self.carrying = None
        self.mission = f"find the {episode.category_name}"
        self._dist = tables.distance(episode.category)
        self.step_count = 0
        self.success = False
        self._set_pose(tables.index(episode.x, episode.y, episode.direction))

    def _set_pose(self, p: int) -> None:
        self.pose_index = p
        x, y, d = self.tables.pose(p)
        self.agent_pos = (x, y)
        self.agent_dir = d

    def _obs(self) -> dict:
        return {
            "image": self.tables.obs_image[self.pose_index].copy(),
            "direction": int(self.agent_dir),
            "target": int(self.episode.category),
        }

    def _info(self) -> dict:
        return {
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
            "dist_to_target": float(self.distance_to_target),
        }

    @property
    def distance_to_target(self) -> int:
        """Actions (End excluded) still needed to reach a success pose from the current pose."""
        return int(self._dist[self.pose_index])

    def set_state(self, state: dict) -> None:
        self._set_source_state(state)
        if state["episode"] is not None:
            episode = Episode(**state["episode"])
            self._start(episode, tables_for(episode.scene_id, self.cfg))
            self.step_count = state["step_count"]
            self.success = state["success"]
            self._set_pose(state["pose_index"])

    # ------------------------------------------------------------------ rendering
    def render_topdown(self, tile_size: int | None = None) -> np.ndarray:
        """Top-down RGB image of the whole house, the agent's view highlighted."""
        return self.get_full_render(True, tile_size or self.tile_size)

    def render_egocentric(self, tile_size: int | None = None) -> np.ndarray:
        """RGB image of what the agent sees (its partial, occluded view)."""
        return self.get_pov_render(tile_size or self.tile_size)

    def _gen_grid(self, width, height):  # MiniGrid's hook; our reset places the scene itself
        raise NotImplementedError("ObjectNavEnv.reset builds the scene from its episode")
