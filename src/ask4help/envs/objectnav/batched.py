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

Autoreset is in the batch; the step that ends an episode returns that episode's metrics and the
next episode's first observation (gymnasium's SAME_STEP convention, as the help loop uses). Where
the episodes come from, one of:

* a **schedule**: each env plays its row of a list of episodes in order (cycling), as
  ``ObjectNavEnv.reset(options={"episode": e})`` does for the fixed val/test lists;
* **drawn from a split** (:meth:`BatchedObjectNav.drawn`, training): env i draws its episodes from
  its own generator, seeded by ``reset(seed)`` with ``seed + i``, with exactly the draws of
  :func:`~ask4help.envs.objectnav.episodes.sample_episode` (scene, then category, then start
  pose), so env i plays the very episodes an ``ObjectNavEnv`` reset with ``seed + i`` plays. The
  draw runs once per *finished episode* (three bounded integers from that env's generator; one
  generator per env cannot be vectorised), never per step.

:meth:`BatchedObjectNav.get_state` / :meth:`set_state` hold the whole batch (poses, step counts,
schedule cursors, generators) as JSON, for exact resume.

The help loop on top of this engine is :mod:`ask4help.help.batched_loop`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ask4help.config import ObjectNavConfig
from ask4help.envs.batched_engine import BatchStep, ScheduledEngine
from ask4help.envs.objectnav.categories import NUM_CATEGORIES
from ask4help.envs.objectnav.episodes import Episode, tables_for
from ask4help.envs.objectnav.pose_tables import END
from ask4help.envs.objectnav.scenes import load_scene, split_scene_ids
from ask4help.errors import Ask4HelpError

NUM_ACTIONS = END + 1


class BatchedObjectNav(ScheduledEngine):
    """``num_envs`` ObjectNav episodes as arrays.

    ``episodes`` is a list per env of the episodes it plays in order (cycling); or build one that
    draws its episodes from a split with :meth:`drawn`. Call :meth:`reset` before stepping."""

    num_actions = NUM_ACTIONS
    metric_keys: tuple[str, ...] = ()

    def __init__(self, episodes: Sequence[Sequence[Episode]] | None = None, cfg: ObjectNavConfig = ObjectNavConfig(),
                 *, split: str | None = None, num_envs: int | None = None):
        if (episodes is None) == (split is None):
            raise Ask4HelpError("BatchedObjectNav needs either a schedule of episodes or a split to draw them from")
        if episodes is not None and (not episodes or not all(episodes)):
            raise Ask4HelpError("BatchedObjectNav needs one non-empty episode list per env")
        if split is not None and (num_envs is None or num_envs < 1):
            raise Ask4HelpError("BatchedObjectNav drawing from a split needs num_envs >= 1")
        self.cfg = cfg
        self.split = split
        self.num_envs = len(episodes) if episodes is not None else int(num_envs)
        self.max_steps = cfg.max_steps
        if split is not None:
            scene_ids = split_scene_ids(split, cfg.splits)  # the order ObjectNavEnv draws scenes in
        else:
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
        n = self.num_envs
        self.cursor = np.zeros(n, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)  # the schedule index of each env's episode
        self.pose = np.zeros(n, dtype=np.int64)
        self.target = np.zeros(n, dtype=np.int64)
        self.lstar = np.zeros(n, dtype=np.int64)  # the episode's shortest path length (End included)
        self.steps = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)
        if episodes is not None:
            # the episodes as arrays: start pose (global), target, L*; each env's schedule as indices
            flat = [e for row in episodes for e in row]
            self.ep_pose = np.array([self._offset[e.scene_id] + self._tables[e.scene_id].index(e.x, e.y, e.direction)
                                     for e in flat], dtype=np.int64)
            self.ep_cat = np.array([e.category for e in flat], dtype=np.int64)
            self.ep_len = np.array([e.shortest_path_length for e in flat], dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum([len(r) for r in episodes])[:-1]])
            self._row_start = starts.astype(np.int64)
            self._row_len = np.array([len(r) for r in episodes], dtype=np.int64)
        else:
            self._draw_tables(scene_ids, offsets)
            self.rngs = [np.random.default_rng() for _ in range(n)]  # reseeded by reset(seed)

    @classmethod
    def drawn(cls, split: str, num_envs: int, cfg: ObjectNavConfig = ObjectNavConfig()) -> BatchedObjectNav:
        """``num_envs`` envs drawing their episodes from ``split`` as ``ObjectNavEnv`` does."""
        return cls(None, cfg, split=split, num_envs=num_envs)

    def _draw_tables(self, scene_ids: list[str], offsets: np.ndarray) -> None:
        """Per scene, its categories; per (scene, category), the start poses sample_episode draws
        from (free poses at least ``min_start_distance`` from success, in the same order)."""
        self._scene_categories: list[tuple[int, ...]] = []
        self._start_poses: list[dict[int, np.ndarray]] = []
        for s, off in zip(scene_ids, offsets.tolist()):
            t = self._tables[s]
            cats = load_scene(s, self.cfg.scene, self.cfg.splits).categories
            free = t.free_poses()
            self._scene_categories.append(cats)
            self._start_poses.append({c: free[t.distance(c)[free] >= self.cfg.splits.min_start_distance] + off
                                      for c in cats})

    # ----------------------------------------------------------------- episodes
    def _start(self, idx: np.ndarray) -> None:
        if self.split is None:
            ep = self._row_start[idx] + self.cursor[idx] % self._row_len[idx]
            self.episode[idx] = ep
            self.pose[idx] = self.ep_pose[ep]
            self.target[idx] = self.ep_cat[ep]
            self.lstar[idx] = self.ep_len[ep]
        else:
            for i in np.asarray(idx).tolist():  # once per finished episode: sample_episode's three draws
                rng = self.rngs[i]
                s = int(rng.integers(len(self._scene_categories)))
                cats = self._scene_categories[s]
                c = int(cats[rng.integers(len(cats))])
                starts = self._start_poses[s][c]
                p = int(starts[rng.integers(len(starts))])
                self.pose[i], self.target[i], self.lstar[i] = p, c, self.dist[c, p] + 1
        self.cursor[idx] += 1
        self.steps[idx] = 0

    def get_state(self) -> dict:
        """The whole batch as JSON-able data (for exact resume)."""
        state = {k: getattr(self, k).tolist() for k in ("cursor", "episode", "pose", "target", "lstar", "steps")}
        if self.split is not None:
            state["rngs"] = [r.bit_generator.state for r in self.rngs]
        return state

    def set_state(self, state: dict) -> None:
        for k in ("cursor", "episode", "pose", "target", "lstar", "steps"):
            value = np.asarray(state[k], dtype=np.int64)
            if value.shape != (self.num_envs,):
                raise Ask4HelpError(f"batched ObjectNav state {k!r} has shape {value.shape}, expected ({self.num_envs},)")
            setattr(self, k, value.copy())
        if self.split is not None:
            for r, s in zip(self.rngs, state["rngs"], strict=True):
                r.bit_generator.state = s

    def observations(self) -> dict[str, np.ndarray]:
        return {"image": self.obs_image[self.pose], "direction": self.pose % 4, "target": self.target.copy()}

    # An observation is fixed by (pose, target): its id, for caching what a frozen agent makes of it
    # (ask4help.agents.feature_cache). observations_of(observation_ids()) == observations(). Target
    # major, so a block of consecutive ids is neighbouring poses of one scene for one target: only
    # the (scene, target) pairs that episodes use get encoded (a scene has ~4 of the 12 categories)
    @property
    def num_observation_ids(self) -> int:
        return len(self.obs_image) * NUM_CATEGORIES

    def observation_ids(self) -> np.ndarray:
        return self.target * len(self.obs_image) + self.pose

    def observations_of(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        target, pose = np.divmod(np.asarray(ids, dtype=np.int64), len(self.obs_image))
        return {"image": self.obs_image[pose], "direction": pose % 4, "target": target}

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) the shortest-path expert's action in every env (a table lookup; it has no memory,
        so ``mask`` changes nothing)."""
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
        lstar = self.lstar.copy()
        spl = np.where(success, lstar / np.maximum(length, lstar), 0.0)
        dist = after.copy()
        final = None
        if done.any():
            final = self.observations()
            self._start(np.flatnonzero(done))
        return BatchStep(self.observations(), reward, end, truncated, success, spl, length.astype(np.float64),
                         dist.astype(np.float64), final_obs=final)


__all__ = ["BatchStep", "BatchedObjectNav"]
