"""3D ObjectNav for a whole batch at once: every env is a row of arrays, frames looked up, not rendered.

The 3D world is static and the agent always stands on the lattice (``HouseWorld.place`` puts it at
a cell centre with one of four headings), so the camera frame is a function of the scene and the
pose. This engine renders each free pose of a scene **once** per process, with MiniWorld, the first
time an env of a batch is in that scene (:func:`scene_frames`: 0.65-1.3 s a scene on one core,
measured: 536 free poses of ``val-0`` at 820 frames/s), and from then on an observation is an
array lookup; later engines of the process (a sweep's points, a calibration's rows) copy them. Everything
else is the pose
graph's tables (``pose_graph.py``), concatenated over the scenes of the run with pose indices offset
per scene: the next pose, the success poses, the distance fields (reward shaping), the expert's
action and the lattice distance to the target. A batch step is a handful of lookups for all N
envs; there is no Python per env step and no rendering after a scene's first visit.

It is *exactly* :class:`~ask4help.envs.objectnav3d.env.ObjectNav3DEnv`, step for step: the same
frames (bit for bit: the same MiniWorld render of the same pose), rewards (the same float64
operations in the same order), terminations, truncations, episode metrics and expert actions
(``tests/test_objectnav3d_batched.py`` checks it over long random action sequences; run it on
every val and test scene with ``benchmarks/bench_objectnav3d.py --check-all``).

Where the episodes come from, one of:

* a **schedule**: each env plays its row of a list of episodes in order (cycling), or the envs take
  the tickets of a :class:`~ask4help.rl.deals.Deal` as they finish episodes. An entry is an
  ``Episode`` (the fixed val/test lists) or an int **reset seed** (episodes drawn from a train
  split, as evaluation and calibration draw them): a seed plays the episode
  ``ObjectNav3DEnv.reset(seed=s)`` draws, so the reference envs and this engine play the same ones;
* **drawn from a split** (:meth:`BatchedObjectNav3D.drawn`, training): env i draws with its own
  generator, seeded by ``reset(seed)`` with ``seed + i``, exactly the draws of the env's ``reset``
  (the scene, then :func:`~ask4help.envs.objectnav3d.episodes.sample_episode`'s category and start
  pose), once per finished episode.

Observation ids (for the frozen agent's feature cache, ``agents/feature_cache.py``): ``target x F +
k`` for the k-th free pose of the run (F free poses in all), so a block of consecutive ids is
neighbouring poses of one scene for one target and no id names a pose nobody can stand on.

Written by hand: no library batches MiniWorld (its envs render and step one at a time).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache, partial

import numpy as np

from ask4help.config import ObjectNav3DConfig
from ask4help.envs.objectnav3d.categories import NUM_CATEGORIES
from ask4help.envs.objectnav3d.episodes import Episode, as_episode, sample_episode
from ask4help.envs.objectnav3d.pose_graph import END
from ask4help.envs.objectnav3d.scenes import load_house, probe_world, scene_graph, split_scene_ids
from ask4help.errors import Ask4HelpError
from ask4help.rl.batched_engine import PoseTableEngine, schedule_entry

NUM_ACTIONS = END + 1


_FRAMES: dict[tuple[str, ObjectNav3DConfig], np.ndarray] = {}  # this process's scenes, least recently used first
_KEEP_FRAMES = 64  # scenes kept per process (~8 MB each)


def scene_frames(scene_id: str, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> np.ndarray:
    """(F_s, H, W, 3) uint8, read-only: the camera frame at every free pose of the scene, in the
    order of ``scene_graph(scene_id).free_poses()`` (:func:`render_scene`), kept for the process
    (64 scenes at most), so the many engines of a sweep or a calibration render each scene once,
    not once per engine; forked workers inherit the scenes kept before the fork (:func:`warm_split`)."""
    key = (scene_id, cfg)
    frames = _FRAMES.pop(key, None)
    if frames is None:
        frames = render_scene(scene_id, cfg)
    _keep(key, frames)
    return frames


def _keep(key: tuple[str, ObjectNav3DConfig], frames: np.ndarray) -> None:
    frames.setflags(write=False)
    _FRAMES[key] = frames
    while len(_FRAMES) > _KEEP_FRAMES:
        _FRAMES.pop(next(iter(_FRAMES)))


def render_scene(scene_id: str, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> np.ndarray:
    """Every free pose's camera frame of the scene, rendered with this process's MiniWorld probe world."""
    g = scene_graph(scene_id, cfg)
    world = probe_world(cfg.nav, cfg.house)
    world.build(load_house(scene_id, cfg))
    poses = g.free_poses().tolist()
    frames = np.empty((len(poses), cfg.nav.frame_height, cfg.nav.frame_width, 3), dtype=np.uint8)
    for k, p in enumerate(poses):
        world.place(*g.pose(p))
        frames[k] = world.render_frame()
    return frames


def warm_split(split: str, executor, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> None:
    """Render the split's scenes not kept yet in ``executor``'s worker processes (each scene once,
    in parallel) and keep them here, so that the workers forked after it look them up: without it
    each forked worker of every stage of a sweep renders every scene it visits again (a val scene
    takes about 0.9 s on one core)."""
    todo = [s for s in split_scene_ids(split, cfg.splits) if (s, cfg) not in _FRAMES][:_KEEP_FRAMES]
    for scene_id, frames in zip(todo, executor.map(partial(render_scene, cfg=cfg), todo)):
        _keep((scene_id, cfg), frames)


@lru_cache(maxsize=1 << 16)
def episode_of_seed(split: str, seed: int, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> Episode:
    """The episode ``ObjectNav3DEnv(split).reset(seed=seed)`` plays (its scene draw, then
    ``sample_episode`` with the same generator). Drawing one takes tens of ms and lanes of many
    operating points play the same episodes, so they are kept (episodes and configs are frozen)."""
    from gymnasium.utils.seeding import np_random

    rng = np_random(int(seed))[0]
    scene_ids = split_scene_ids(split, cfg.splits)
    return sample_episode(scene_ids[int(rng.integers(len(scene_ids)))], rng, cfg)


class BatchedObjectNav3D(PoseTableEngine):
    """``num_envs`` 3D ObjectNav episodes as arrays (module docstring).

    ``episodes``: one list per env of the episodes (or reset seeds of ``split``) it plays in order,
    cycling; or build one that draws from a split with :meth:`drawn`. Call :meth:`reset` first."""

    name = "objectnav3d"
    num_actions = NUM_ACTIONS
    END = END
    metric_keys: tuple[str, ...] = ()

    def __init__(
        self,
        episodes: Sequence[Sequence[Episode | int]] | None = None,
        cfg: ObjectNav3DConfig = ObjectNav3DConfig(),
        *,
        split: str | None = None,
        num_envs: int | None = None,
    ):
        self._init_source(episodes, split, num_envs, cfg)
        resolved = None
        if episodes is not None:
            resolved = [self._resolve(e, split) for e in self.deal.episodes]
            scene_ids = sorted({e.scene_id for e in resolved})
        else:
            scene_ids = split_scene_ids(split, cfg.splits)  # the order ObjectNav3DEnv draws scenes in
        self.scene_ids = scene_ids
        self._build_tables(scene_ids)
        self._init_state(self.num_envs)
        if resolved is not None:
            scene_index = {s: k for k, s in enumerate(scene_ids)}

            def start(e):
                k = scene_index[e.scene_id]
                return k * self._poses + self._graphs[k].index(e.i, e.j, e.heading)

            self._set_schedule(resolved, start, lambda e: e.category, lambda e: e.shortest_path_length)
        else:
            self._draw_tables()
            self.rngs = [np.random.default_rng() for _ in range(self.num_envs)]  # reseeded by reset(seed)

    @classmethod
    def drawn(cls, split: str, num_envs: int, cfg: ObjectNav3DConfig = ObjectNav3DConfig()) -> BatchedObjectNav3D:
        """``num_envs`` envs drawing their episodes from ``split`` as ``ObjectNav3DEnv`` does."""
        return cls(None, cfg, split=split, num_envs=num_envs)

    def _resolve(self, entry, split: str | None) -> Episode:
        """A schedule's entry: an episode, or a reset seed of ``split`` (the episode it draws)."""
        return schedule_entry(
            entry, split, lambda sp, seed: episode_of_seed(sp, seed, self.cfg), as_episode, "BatchedObjectNav3D"
        )

    # ----------------------------------------------------------------- tables
    def _build_tables(self, scene_ids: list[str]) -> None:
        graphs = [scene_graph(s, self.cfg) for s in scene_ids]
        sizes = {g.num_poses for g in graphs}
        if len(sizes) != 1:  # every house of a config has the same lattice
            raise Ask4HelpError(f"the scenes of a BatchedObjectNav3D need one lattice size, got {sorted(sizes)}")
        self._graphs = graphs
        self._poses = P = sizes.pop()
        offsets = np.arange(len(graphs), dtype=np.int64) * P
        self.next_pose = np.concatenate([g.next_pose + o for g, o in zip(graphs, offsets)])
        none = np.zeros(P, dtype=bool)
        # (categories, poses): success poses, distance fields, the expert's action; (categories, cells) metres
        self.success = np.stack(
            [np.concatenate([g.success.get(c, none) for g in graphs]) for c in range(NUM_CATEGORIES)]
        )
        self.dist = np.stack([np.concatenate([g.distance(c) for g in graphs]) for c in range(NUM_CATEGORIES)])
        self.expert = np.stack([np.concatenate([g.expert_actions(c) for g in graphs]) for c in range(NUM_CATEGORIES)])
        self.geodesic = np.stack([np.concatenate([g.geodesic(c) for g in graphs]) for c in range(NUM_CATEGORIES)])
        free = np.concatenate([g.free_poses() + o for g, o in zip(graphs, offsets)])
        self.free_index = np.full(len(graphs) * P, -1, dtype=np.int64)
        self.free_index[free] = np.arange(len(free))
        self.free_pose = free  # (F,) the global pose of each free index
        nav = self.cfg.nav
        # frames of the free poses, filled one scene at a time on its first visit from scene_frames
        # (np.zeros: the OS backs only the pages written)
        self.frames = np.zeros((len(free), nav.frame_height, nav.frame_width, 3), dtype=np.uint8)
        self.rendered = np.zeros(len(graphs), dtype=bool)

    def _draw_tables(self) -> None:
        """Per scene, its categories (the house's order, as sample_episode draws them); per (scene,
        category), the start poses sample_episode draws from (global indices, in the same order)."""
        self._scene_categories: list[tuple[int, ...]] = []
        self._start_poses: list[dict[int, np.ndarray]] = []
        for k, (s, g) in enumerate(zip(self.scene_ids, self._graphs)):
            cats = tuple(int(c) for c in load_house(s, self.cfg).categories)
            free = g.free_poses()
            self._scene_categories.append(cats)
            self._start_poses.append(
                {c: free[g.distance(c)[free] >= self.cfg.splits.min_start_distance] + k * self._poses for c in cats}
            )

    def render_scenes(self, scenes: np.ndarray) -> None:
        """Fill :attr:`frames` for the scenes ``scenes`` (indices into :attr:`scene_ids`) not done
        yet: every free pose's frame (:func:`scene_frames`, rendered once per process)."""
        if self.rendered[scenes].all():  # every step once the scenes are in: no np.unique, no loop
            return
        for k in np.unique(scenes).tolist():
            if self.rendered[k]:
                continue
            first = self.free_index[
                k * self._poses + self._graphs[k].free_poses()[0]
            ]  # a scene's free poses are consecutive
            frames = scene_frames(self.scene_ids[k], self.cfg)
            self.frames[first : first + len(frames)] = frames
            self.rendered[k] = True

    # ----------------------------------------------------------------- observations
    def observations(self) -> dict[str, np.ndarray]:
        self.render_scenes(self.pose // self._poses)
        return {"rgb": self.frames[self.free_index[self.pose]], "target": self.target.copy()}

    @property
    def num_observation_ids(self) -> int:
        return len(self.free_pose) * NUM_CATEGORIES

    def observation_ids(self) -> np.ndarray:
        return self.target * len(self.free_pose) + self.free_index[self.pose]

    def observations_of(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        target, k = np.divmod(np.asarray(ids, dtype=np.int64), len(self.free_pose))
        self.render_scenes(self.free_pose[k] // self._poses)
        return {"rgb": self.frames[k], "target": target}

    def _is_success(self, pose: np.ndarray) -> np.ndarray:
        return self.success[self.target, pose]

    def distance_to_target(self) -> np.ndarray:
        """(N,) metres along the lattice to the nearest cell with a success pose (``dist_to_target``)."""
        return self.geodesic[self.target, self.pose // 4]


__all__ = ["BatchedObjectNav3D", "episode_of_seed", "render_scene", "scene_frames", "warm_split"]
