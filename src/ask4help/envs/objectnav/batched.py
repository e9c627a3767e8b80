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
  ``ObjectNavEnv.reset(options={"episode": e})`` does for the fixed val/test lists, or the envs
  take the tickets of a :class:`~ask4help.rl.deals.Deal` as they finish episodes;
* **drawn from a split** (:meth:`BatchedObjectNav.drawn`, training): env i draws its episodes from
  its own generator, seeded by ``reset(seed)`` with ``seed + i``, with exactly the draws of
  :func:`~ask4help.envs.objectnav.episodes.sample_episode` (scene, then category, then start
  pose), so env i plays the very episodes an ``ObjectNavEnv`` reset with ``seed + i`` plays. The
  draw runs once per *finished episode* (three bounded integers from that env's generator; one
  generator per env cannot be vectorised), never per step.

:meth:`BatchedObjectNav.get_state` / :meth:`set_state` hold the whole batch (poses, step counts,
the deal's place, generators) as JSON, for exact resume.

The help loop on top of this engine is :mod:`ask4help.help.loop`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np

from ask4help.config import ObjectNavConfig
from ask4help.envs.objectnav.categories import NUM_CATEGORIES
from ask4help.envs.objectnav.episodes import Episode, tables_for
from ask4help.envs.objectnav.pose_tables import END, PoseTables, has_pose_tables, keep_pose_tables
from ask4help.envs.objectnav.scenes import load_scene, split_scene_ids
from ask4help.rl.batched_engine import BatchStep, PoseTableEngine

NUM_ACTIONS = END + 1


def scene_tables(scene_id: str, cfg: ObjectNavConfig = ObjectNavConfig()) -> PoseTables:
    """A scene's pose tables with what the engine reads of them: every category's distance field
    and expert actions."""
    tables = tables_for(scene_id, cfg)
    for c in range(NUM_CATEGORIES):
        tables.expert_actions(c)
    return tables


def warm_split(split: str, executor, cfg: ObjectNavConfig = ObjectNavConfig()) -> None:
    """Compute the split's scenes' pose tables not kept yet in ``executor``'s worker processes
    (each scene once, in parallel) and keep them here, so that the workers forked after it look
    them up: without it each forked worker of every stage of a sweep computes every scene it plays
    again (about 0.2 s a scene on one core)."""
    key = (cfg.scene, cfg.splits, cfg.view_size)
    todo = [s for s in split_scene_ids(split, cfg.splits) if not has_pose_tables(s, *key)]
    for scene_id, tables in zip(todo, executor.map(partial(scene_tables, cfg=cfg), todo)):
        keep_pose_tables(scene_id, *key, tables)


class BatchedObjectNav(PoseTableEngine):
    """``num_envs`` ObjectNav episodes as arrays.

    ``episodes`` is a list per env of the episodes it plays in order (cycling); or build one that
    draws its episodes from a split with :meth:`drawn`. Call :meth:`reset` before stepping."""

    name = "ObjectNav"
    num_actions = NUM_ACTIONS
    END = END
    metric_keys: tuple[str, ...] = ()

    def __init__(
        self,
        episodes: Sequence[Sequence[Episode]] | None = None,
        cfg: ObjectNavConfig = ObjectNavConfig(),
        *,
        split: str | None = None,
        num_envs: int | None = None,
    ):
        self._init_source(episodes, split, num_envs, cfg)
        if self.split is not None:
            scene_ids = split_scene_ids(split, cfg.splits)  # the order ObjectNavEnv draws scenes in
        else:
            scene_ids = sorted({e.scene_id for e in self.deal.episodes})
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
        self._init_state(self.num_envs)
        if episodes is not None:

            def start(e):
                return self._offset[e.scene_id] + self._tables[e.scene_id].index(e.x, e.y, e.direction)

            self._set_schedule(self.deal.episodes, start, lambda e: e.category, lambda e: e.shortest_path_length)
        else:
            self._draw_tables(scene_ids, offsets)
            self.rngs = [np.random.default_rng() for _ in range(self.num_envs)]  # reseeded by reset(seed)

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
            self._start_poses.append(
                {c: free[t.distance(c)[free] >= self.cfg.splits.min_start_distance] + off for c in cats}
            )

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

    def _is_success(self, pose: np.ndarray) -> np.ndarray:
        return ((self.visible[pose] >> self.target) & 1) == 1

    def distance_to_target(self) -> np.ndarray:
        return self.dist[self.target, self.pose]


__all__ = ["BatchStep", "BatchedObjectNav"]
