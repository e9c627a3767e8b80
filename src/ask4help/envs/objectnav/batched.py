"""ObjectNav for a whole batch at once: every env of a run is a row of arrays, one ``step`` for all.

The ObjectNav world is static, so a state is a pose index and an episode's target; every
per-scene table (:mod:`ask4help.envs.objectnav.pose_tables`) is concatenated over the scenes of
the run into global arrays, pose indices offset per scene. A batch step is then a handful of
array lookups for all N envs: the next pose, the observation, the success test, the distance field
(reward shaping) and the expert's action; there is no Python per env.

It is *exactly* :class:`~ask4help.envs.objectnav.env.ObjectNavEnv`, step for step: the same
observations, rewards (the same float64 operations in the same order), terminations,
truncations, episode metrics and expert actions (``tests/test_objectnav_batched.py`` checks it
over long random action sequences on every val and test scene).

Autoreset is in the batch: each env plays its row of a schedule of episodes in order (cycling);
the step that ends an episode returns that episode's metrics and the next episode's first
observation (gymnasium's SAME_STEP convention, as the help loop uses).

Not yet here (issue 13): the help loop and PPO on top of this engine; today they still step
``ObjectNavEnv`` per env.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ask4help.config import ObjectNavConfig
from ask4help.envs.objectnav.categories import NUM_CATEGORIES
from ask4help.envs.objectnav.episodes import Episode, tables_for
from ask4help.envs.objectnav.pose_tables import END
from ask4help.errors import Ask4HelpError


@dataclass
class BatchStep:
    """One batched step (arrays over the N envs)."""

    obs: dict[str, np.ndarray]  # after autoreset: the next episode's first observation where done
    reward: np.ndarray  # float64
    terminated: np.ndarray
    truncated: np.ndarray
    # metrics of the episodes that ended here (valid where terminated | truncated)
    success: np.ndarray
    spl: np.ndarray
    episode_length: np.ndarray
    dist_to_target: np.ndarray


class BatchedObjectNav:
    """``num_envs`` ObjectNav episodes as arrays, over the scenes of ``scene_ids``.

    ``schedule`` is a list per env of the episodes it plays in order (cycling); call
    :meth:`reset` before stepping."""

    def __init__(self, episodes: Sequence[Sequence[Episode]], cfg: ObjectNavConfig = ObjectNavConfig()):
        if not episodes or not all(episodes):
            raise Ask4HelpError("BatchedObjectNav needs one non-empty episode list per env")
        self.cfg = cfg
        self.num_envs = len(episodes)
        scene_ids = sorted({e.scene_id for row in episodes for e in row})
        tables = [tables_for(s, cfg) for s in scene_ids]
        sizes = [len(t.visible_categories) for t in tables]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._offset = dict(zip(scene_ids, offsets.tolist()))
        self._tables = dict(zip(scene_ids, tables))
        self.obs_image = np.concatenate([t.obs_image for t in tables])
        self.next_pose = np.concatenate([t.next_pose + o for t, o in zip(tables, offsets)])
        self.visible = np.concatenate([t.visible_categories for t in tables])
        # (categories, poses): the distance field and the expert's action of every category
        self.dist = np.stack([np.concatenate([t.distance(c) for t in tables]) for c in range(NUM_CATEGORIES)])
        self.expert = np.stack([np.concatenate([t.expert_actions(c) for t in tables]) for c in range(NUM_CATEGORIES)])
        # the episodes as arrays: start pose (global), target, L*; each env's schedule as indices
        flat = [e for row in episodes for e in row]
        self.ep_pose = np.array([self._offset[e.scene_id] + self._tables[e.scene_id].index(e.x, e.y, e.direction)
                                 for e in flat], dtype=np.int64)
        self.ep_cat = np.array([e.category for e in flat], dtype=np.int64)
        self.ep_len = np.array([e.shortest_path_length for e in flat], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum([len(r) for r in episodes])[:-1]])
        self._row_start = starts.astype(np.int64)
        self._row_len = np.array([len(r) for r in episodes], dtype=np.int64)
        n = self.num_envs
        self.cursor = np.zeros(n, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)
        self.pose = np.zeros(n, dtype=np.int64)
        self.target = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)

    # ----------------------------------------------------------------- episodes
    def _start(self, idx: np.ndarray) -> None:
        ep = self._row_start[idx] + self.cursor[idx] % self._row_len[idx]
        self.cursor[idx] += 1
        self.episode[idx] = ep
        self.pose[idx] = self.ep_pose[ep]
        self.target[idx] = self.ep_cat[ep]
        self.steps[idx] = 0

    def reset(self) -> dict[str, np.ndarray]:
        """Every env starts the first episode of its schedule."""
        self.cursor[:] = 0
        self._start(self._rows)
        return self.observations()

    def observations(self) -> dict[str, np.ndarray]:
        return {"image": self.obs_image[self.pose], "direction": self.pose % 4, "target": self.target.copy()}

    def expert_actions(self) -> np.ndarray:
        """(N,) the shortest-path expert's action in every env (a table lookup)."""
        return self.expert[self.target, self.pose]

    def distance_to_target(self) -> np.ndarray:
        return self.dist[self.target, self.pose]

    # ----------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> BatchStep:
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if ((a < 0) | (a > END)).any():
            raise Ask4HelpError(f"ObjectNav actions are 0..{END}, got {a[(a < 0) | (a > END)][:3].tolist()}")
        r = self.cfg.reward
        self.steps += 1
        end = a == END
        success = end & (((self.visible[self.pose] >> self.target) & 1) == 1)
        before = self.dist[self.target, self.pose]
        moved = self.next_pose[self.pose, np.minimum(a, END - 1)]
        self.pose = np.where(end, self.pose, moved)
        after = self.dist[self.target, self.pose]
        reward = np.full(self.num_envs, r.step_penalty, dtype=np.float64)
        reward = np.where(end, reward + np.where(success, r.success_reward, r.failed_end_penalty),
                          reward + r.shaping_weight * (before - after).astype(np.float64))
        truncated = ~end & (self.steps >= self.cfg.max_steps)
        done = end | truncated
        length = self.steps.copy()
        lstar = self.ep_len[self.episode]
        spl = np.where(success, lstar / np.maximum(length, lstar), 0.0)
        dist = after.copy()
        if done.any():
            self._start(np.flatnonzero(done))
        return BatchStep(self.observations(), reward, end, truncated, success, spl, length.astype(np.float64),
                         dist.astype(np.float64))


__all__ = ["BatchStep", "BatchedObjectNav"]
