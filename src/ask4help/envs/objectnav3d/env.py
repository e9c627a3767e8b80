"""The 3D ObjectNav gymnasium environment: RGB egocentric ObjectNav in MiniWorld houses.

* Actions: 0 MoveAhead (``Nav3DConfig.step`` = 0.5 m), 1 RotateLeft, 2 RotateRight (90 degrees),
  3 End. A MoveAhead into a wall or an object leaves the agent where it is (MiniWorld's collision
  rule) and costs its step.
* Observation: a Dict, ``"rgb"`` (frame_height, frame_width, 3) uint8, MiniWorld's render of the
  agent's camera (80 x 60, 90 degrees horizontal field of view), and ``"target"``, the category
  index. ``render()`` (``render_mode="rgb_array"``) is a top-down map of the house for people;
  :meth:`render_egocentric` the camera at 320 x 240.
* Success: End while a target-category object is within ``success_distance`` (1.0 m, centre to
  centre) and in the camera's view (``pose_graph.sees``: its centre inside the field of view, the
  line to it crossing no wall and no other object).
* The episode ends on End (terminated) or after ``max_steps`` actions (truncated).
* Reward (for training agents, ``NavRewardConfig``): the success reward on success, a step penalty,
  and the shaping weight x the drop of the shortest-path distance (in actions) to success.

At episode end ``info["episode_metrics"]`` holds success, spl, episode_length and dist_to_target
(metres along the lattice to the nearest position with a success pose; on every step it is also in
``info``). ``get_state()`` / ``set_state()`` snapshot the episode, pose, step count and RNG.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
from gymnasium import spaces

from ask4help.config import ObjectNav3DConfig
from ask4help.envs.episodic import PoseLatticeNav
from ask4help.envs.objectnav3d.categories import NUM_CATEGORIES
from ask4help.envs.objectnav3d.episodes import Episode, as_episode, sample_episode
from ask4help.envs.objectnav3d.pose_graph import PoseGraph
from ask4help.envs.objectnav3d.scenes import load_house, scene_graph, split_scene_ids
from ask4help.envs.objectnav3d.world import HouseWorld

NUM_ACTIONS = 4


class ObjectNav3DEnv(PoseLatticeNav, HouseWorld):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        split: str = "train-agent",
        config: ObjectNav3DConfig | None = None,
        episodes: Sequence[Episode] | None = None,
        render_mode: str | None = None,
    ):
        self._init_source(split, config or ObjectNav3DConfig(), episodes, split_scene_ids)
        super().__init__(self.cfg.nav, self.cfg.house, render_mode=render_mode)
        nav = self.cfg.nav
        self.max_steps = self.cfg.max_steps
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = spaces.Dict(
            {
                "rgb": spaces.Box(0, 255, (nav.frame_height, nav.frame_width, 3), dtype=np.uint8),
                "target": spaces.Discrete(NUM_CATEGORIES),
            }
        )
        self.episode: Episode | None = None
        self.graph: PoseGraph | None = None
        self.pose_index = -1
        self.step_count = 0
        self.success = False
        self._looked_up = False  # lookup_observations
        self._free_poses: np.ndarray | None = None  # the scene's, for a looked-up frame's index

    # ------------------------------------------------------------------ gymnasium API
    _episode_from = staticmethod(as_episode)
    _sampler = staticmethod(sample_episode)

    @property
    def _poses(self) -> PoseGraph:
        return self.graph

    # ------------------------------------------------------------------ task state
    def _start(
        self, episode: Episode, pose_index: int | None = None, step_count: int = 0, success: bool = False
    ) -> None:
        self.build(load_house(episode.scene_id, self.cfg))
        self.episode = episode
        self.graph = scene_graph(episode.scene_id, self.cfg)
        self._free_poses = None
        self._dist = self.graph.distance(episode.category)
        self.step_count = int(step_count)
        self.success = bool(success)
        start = self.graph.index(episode.i, episode.j, episode.heading)
        self._set_pose(start if pose_index is None else int(pose_index))

    def _set_pose(self, p: int) -> None:
        self.pose_index = p
        self.place(*self.graph.pose(p))

    def _obs(self) -> dict:
        return {"rgb": self._frame(), "target": int(self.episode.category)}

    def _frame(self) -> np.ndarray:
        if not self._looked_up:
            return self.render_frame()
        from ask4help.envs.objectnav3d.batched import scene_frames

        if self._free_poses is None:
            self._free_poses = self.graph.free_poses()
        frames = scene_frames(self.episode.scene_id, self.cfg)
        return frames[int(np.searchsorted(self._free_poses, self.pose_index))].copy()

    @contextmanager
    def lookup_observations(self) -> Iterator[None]:
        """Observations inside are looked up in the scene's frames instead of rendered: every free
        pose rendered once per process and kept (``objectnav3d.batched.scene_frames``, the batched
        engine's; the same pixels as a render here, ``tests/test_objectnav3d_batched.py``). For
        callers that play many episodes of the same scenes on these envs, such as the oracle's traces."""
        self._looked_up = True
        try:
            yield
        finally:
            self._looked_up = False

    @property
    def distance_to_target(self) -> float:
        """Metres along the lattice from the agent's cell to the nearest cell with a success pose."""
        return float(self.graph.geodesic(self.episode.category)[self.pose_index // 4])

    def _info(self) -> dict:
        return {
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
            "dist_to_target": self.distance_to_target,
        }

    def set_state(self, state: dict) -> None:
        self._set_source_state(state)
        if state["episode"] is not None:
            self._start(as_episode(state["episode"]), state["pose_index"], state["step_count"], state["success"])

    # ------------------------------------------------------------------ rendering
    def render(self):
        """The top-down map of the house (``rgb_array``), for people."""
        return self.render_topdown()


__all__ = ["NUM_ACTIONS", "ObjectNav3DEnv"]
