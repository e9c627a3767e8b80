"""Rearrangement for a whole batch at once: every env of a run is a row of arrays, one ``step`` for all.

The world is dynamic (objects are picked up, dropped, opened and closed), so the state of env i is
its rows of arrays: the agent's pose, the step count, the pickupables' cells (``(-1, -1)`` for the
held one), the openables' openness, the held object, the episode's goal cells and openness, the
start energies, and the per-cell occupancy (``cell_kind`` / ``cell_index``, as the env keeps them)
with the MiniGrid encoding and see-behind flag of every cell of the current and the goal room. A
batch step is array operations over all N envs: the action's effect (rotate, move, pick up, open
or close, drop with snap: ``rules.py``), the energies and reward, done flags and the episode
metrics (``fixed_strict``, ``misplaced``, ``energy``, success; SPL and distance to target are
NaN as in the env); only the rows whose objects changed are re-encoded.

**Observations are rendered in batch**: each view cell is a gather from the padded encoded room
at an offset per heading (MiniGrid's slice and rotations, precomputed); the occlusion is MiniGrid's
``process_vis`` for the current and goal views of all N envs together, one table lookup per view
row (:func:`process_vis`); then the held object is drawn at the agent's cell. No MiniGrid
``Grid`` is built.

It is *exactly* :class:`~ask4help.envs.rearrangement.env.RearrangementEnv`, step for step: the
same observations, rewards (the same float64 operations in the same order), terminations,
truncations, episode metrics and expert actions (``tests/test_rearrangement_batched.py``, over long
random action sequences on every val and test scene).

**The expert** (:class:`~ask4help.envs.rearrangement.expert.RearrangementExpert`) is a planner, not a
table: its answer depends on the current object layout and on what it remembers of the episode
(failure counts, its target, whether it is parking), so it is answered per queried env, on a
light view of row i (no env object), by the expert's own code: the breadth-first search over
poses (:func:`~ask4help.envs.rearrangement.expert.pose_bfs_fast`, the reference's search in the same
order, layer by layer over precomputed successor lists: the same answer, about 2x faster), then
:meth:`~ask4help.envs.rearrangement.expert.RearrangementExpert.decide` (ranking the misplaced
objects, parking). Why not as arrays: a search vectorised over the queried envs (one array step
per BFS layer, every env at once) was built, checked equal and measured; the ~40 sequential
layers of a 9 x 9 room's pose graph cost more than the envs do, so it was 4x slower than the
per-env search at 4 envs asking, 1.6x at 16, and only equal from 64 to 256 (on one core), and it
was dropped. The decision branches on each episode's memory and a handful of objects (about
110-170 µs per query; ``benchmarks/bench_rearrangement_engine.py`` measures both parts). Because the
expert remembers its queries, :meth:`expert_actions` answers only the envs it is asked for (the
help loop asks where the expert acts, as the reference engine queries only there), and its memory
is part of :meth:`get_state`, so resume is exact.

Episodes, autoreset and state are as in :class:`~ask4help.envs.objectnav.batched.BatchedObjectNav`:
a **schedule** (a :class:`~ask4help.rl.deals.Deal`, or one list per env that env i plays
in order, cycling, as ``reset(options={"episode": e})``; an entry may be an int **reset seed** of
the split given, which plays the episode ``RearrangementEnv.reset(seed=s)`` draws:
:func:`episode_of_seed`, how evaluation and calibration draw train-ask episodes), or
**drawn from a split** (:meth:`BatchedRearrangement.drawn`): env i's generator is seeded with
``seed + i`` and draws exactly what ``RearrangementEnv.reset`` draws (the scene, then
:func:`~ask4help.envs.rearrangement.episodes.sample_episode`), once per finished episode. The step
that ends an episode returns its metrics and the next episode's first observation (SAME_STEP).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict

import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX
from minigrid.core.world_object import Door, Wall

from ask4help.config import RearrangementConfig
from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.env import (
    DONE,
    DROP,
    EMPTY,
    MOVE_AHEAD,
    NUM_ACTIONS,
    OPEN_CLOSE,
    OPENABLE,
    PICKUP,
    PICKUPABLE,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    WALL,
    as_episode,
    make_pickupable,
)
from ask4help.envs.rearrangement.episodes import Episode, sample_episode, scene_for
from ask4help.envs.rearrangement.rows import RowView, episode_of_seed
from ask4help.envs.rearrangement.scenes import FURNITURE_COLOUR, NUM_KINDS, split_scene_ids
from ask4help.envs.rearrangement.visibility import process_vis, view_offsets
from ask4help.errors import Ask4HelpError
from ask4help.rl.batched_engine import BatchStep, ScheduledEngine, schedule_entry

METRIC_KEYS = ("fixed_strict", "misplaced", "energy")
_DX = np.array([v[0] for v in rules.DIR_VEC], dtype=np.int64)
_DY = np.array([v[1] for v in rules.DIR_VEC], dtype=np.int64)
_EMPTY_ENC = (OBJECT_TO_IDX["empty"], 0, 0)


class BatchedRearrangement(ScheduledEngine):
    """``num_envs`` rearrangement episodes as arrays.

    ``episodes`` is a list per env of the episodes it plays in order (cycling); or build one that
    draws its episodes from a split with :meth:`drawn`. Call :meth:`reset` before stepping."""

    num_actions = NUM_ACTIONS
    metric_keys = METRIC_KEYS

    def __init__(
        self,
        episodes: Sequence[Sequence[Episode | int]] | None = None,
        cfg: RearrangementConfig = RearrangementConfig(),
        *,
        split: str | None = None,
        num_envs: int | None = None,
    ):
        from ask4help.envs.rearrangement.expert import RearrangementExpert

        self._init_source(episodes, split, num_envs, cfg)
        n = self.num_envs
        if episodes is None:
            self.scene_ids = split_scene_ids(split, cfg.splits)  # the order RearrangementEnv draws scenes in
            self.episodes = None
        else:
            self.episodes = [self._resolve(e, split) for e in self.deal.episodes]
            self.scene_ids = sorted({e.scene_id for e in self.episodes})
        self.scenes = [scene_for(s, cfg) for s in self.scene_ids]
        self._scene_index = {s: k for k, s in enumerate(self.scene_ids)}
        self._build_scene_tables()
        self.v = v = cfg.view_size
        self._ox, self._oy = view_offsets(v)
        s, p, o, w = cfg.room.size, self.num_pick, self.num_open, cfg.room.size + 2 * v
        self._rows = np.arange(n)
        self.scene = np.zeros(n, dtype=np.int64)
        self.x, self.y, self.d = (np.zeros(n, dtype=np.int64) for _ in range(3))
        self.steps = np.zeros(n, dtype=np.int64)
        self.cursor = np.zeros(n, dtype=np.int64)
        self.held = np.full(n, -1, dtype=np.int64)
        self.cells = np.zeros((n, p, 2), dtype=np.int64)
        self.goal_cells = np.zeros((n, p, 2), dtype=np.int64)
        self.open = np.zeros((n, o), dtype=bool)
        self.goal_open = np.zeros((n, o), dtype=bool)
        self.start_energies = np.zeros((n, p + o), dtype=np.float64)
        self.cell_kind = np.zeros((n, s, s), dtype=np.int8)
        self.cell_index = np.full((n, s, s), -1, dtype=np.int64)
        # the encoded rooms, padded by V grey-wall cells on every side (MiniGrid's outside)
        self.enc = np.zeros((n, w, w, 3), dtype=np.uint8)
        self.see = np.zeros((n, w, w), dtype=bool)
        self.goal_enc = np.zeros((n, w, w, 3), dtype=np.uint8)
        self.goal_see = np.zeros((n, w, w), dtype=bool)
        self.current: list[Episode | None] = [None] * n
        self.expert = RearrangementExpert()
        self._views = [RowView(self, i) for i in range(n)]
        if self.split is not None:
            self.rngs = [np.random.default_rng() for _ in range(n)]  # reseeded by reset(seed)

    @classmethod
    def drawn(
        cls, split: str, num_envs: int, cfg: RearrangementConfig = RearrangementConfig()
    ) -> BatchedRearrangement:
        """``num_envs`` envs drawing their episodes from ``split`` as ``RearrangementEnv`` does."""
        return cls(None, cfg, split=split, num_envs=num_envs)

    def _resolve(self, entry, split: str | None) -> Episode:
        """A schedule's entry: an episode, or a reset seed of ``split`` (the episode it draws)."""
        return schedule_entry(
            entry, split, lambda sp, seed: episode_of_seed(sp, seed, self.cfg), as_episode, "BatchedRearrangement"
        )

    def _build_scene_tables(self) -> None:
        """Per scene: the padded encoding and see-behind of its fixed room (walls, furniture, empty
        floor), its occupancy, where its openables stand and how they encode, its objects' codes."""
        cfg, scenes = self.cfg, self.scenes
        s, v = cfg.room.size, cfg.view_size
        w = s + 2 * v
        k = len(scenes)
        self.num_pick = len(scenes[0].kinds)
        self.num_open = len(scenes[0].openables)
        if any(len(sc.kinds) != self.num_pick or len(sc.openables) != self.num_open for sc in scenes):
            raise Ask4HelpError("BatchedRearrangement needs every scene to have the same numbers of objects")
        outside = Wall().encode()
        self.base_enc = np.zeros((k, w, w, 3), dtype=np.uint8)
        self.base_enc[:] = outside
        self.base_see = np.zeros((k, w, w), dtype=bool)
        self.base_kind = np.zeros((k, s, s), dtype=np.int8)
        self.base_index = np.full((k, s, s), -1, dtype=np.int64)
        self.open_xy = np.zeros((k, self.num_open, 2), dtype=np.int64)
        self.door_enc = np.zeros((k, self.num_open, 2, 3), dtype=np.uint8)  # [closed, open]
        self.kinds = np.zeros((k, self.num_pick), dtype=np.int64)
        self.kind_enc = np.array([make_pickupable(q).encode() for q in range(NUM_KINDS)], dtype=np.uint8)
        for q, sc in enumerate(scenes):
            inner = self.base_enc[q, v : v + s, v : v + s]
            inner[:] = _EMPTY_ENC
            self.base_see[q, v : v + s, v : v + s] = True
            furniture = set(sc.furniture)
            for x, y in np.argwhere(sc.walls):
                colour = FURNITURE_COLOUR if (int(x), int(y)) in furniture else "grey"
                inner[x, y] = Wall(colour).encode()
                self.base_see[q, v + x, v + y] = False
            self.base_kind[q] = np.where(sc.walls, WALL, EMPTY)
            for j, (x, y, colour) in enumerate(sc.openables):
                self.open_xy[q, j] = (x, y)
                self.door_enc[q, j, 0] = Door(colour, is_open=False).encode()
                self.door_enc[q, j, 1] = Door(colour, is_open=True).encode()
                self.base_kind[q, x, y] = OPENABLE
                self.base_index[q, x, y] = j
            self.kinds[q] = sc.kinds

    # ----------------------------------------------------------------- rooms
    def _encode(self, idx: np.ndarray, goal: bool) -> None:
        """(Re)build rows ``idx``'s encoded room (the current one, with its occupancy; or the goal)."""
        v = self.v
        sc = self.scene[idx]
        cells = self.goal_cells[idx] if goal else self.cells[idx]
        openness = self.goal_open[idx] if goal else self.open[idx]
        enc, see = self.base_enc[sc], self.base_see[sc].copy()
        rows = np.arange(len(idx))
        if not goal:
            kind, index = self.base_kind[sc], self.base_index[sc].copy()
        for j in range(self.num_open):
            ox, oy = self.open_xy[sc, j, 0], self.open_xy[sc, j, 1]
            op = openness[:, j]
            enc[rows, ox + v, oy + v] = self.door_enc[sc, j, op.astype(np.int64)]
            see[rows, ox + v, oy + v] = op
        for j in range(self.num_pick):
            cx, cy = cells[:, j, 0], cells[:, j, 1]
            on = cx >= 0
            r = rows[on]
            enc[r, cx[on] + v, cy[on] + v] = self.kind_enc[self.kinds[sc[on], j]]
            if not goal:
                kind[r, cx[on], cy[on]] = PICKUPABLE
                index[r, cx[on], cy[on]] = j
        if goal:
            self.goal_enc[idx], self.goal_see[idx] = enc, see
        else:
            self.enc[idx], self.see[idx] = enc, see
            self.cell_kind[idx], self.cell_index[idx] = kind, index

    def _energies(self) -> np.ndarray:
        """(N, P + O) per-object energies now (``RearrangementEnv.energies`` for every env)."""
        cells = self.cells.copy()
        h = self.held >= 0
        rows = self._rows[h]
        cells[rows, self.held[h], 0] = self.x[h]
        cells[rows, self.held[h], 1] = self.y[h]
        dist = np.abs(cells - self.goal_cells).sum(axis=2).astype(np.float64)
        e = 0.5 + 0.5 * np.minimum(dist / self.cfg.energy_barrier, 1.0)
        at_goal = dist == 0
        at_goal[rows, self.held[h]] = False
        e[rows, self.held[h]] = np.maximum(e[rows, self.held[h]], 0.5)
        pick = np.where(at_goal, 0.0, e)
        return np.concatenate([pick, (self.open != self.goal_open).astype(np.float64)], axis=1)

    def _metrics(self, end: np.ndarray) -> dict[str, np.ndarray]:
        """``rules.episode_metrics`` of every env, from its start energies and ``end``."""
        start = self.start_energies
        s0, s1 = start > 0, end > 0
        n0 = s0.sum(axis=1)
        newly = (s1 & ~s0).sum(axis=1)
        fixed = (s0 & ~s1).sum(axis=1)
        e0, e1 = start.sum(axis=1), end.sum(axis=1)
        safe_n0 = np.maximum(n0, 1)
        prop_fixed = np.where(n0 > 0, fixed / safe_n0, 1.0)
        misplaced = np.where(n0 > 0, s1.sum(axis=1) / safe_n0, np.where(s1.any(axis=1), np.inf, 0.0))
        energy = np.where(e0 > 0, e1 / np.where(e0 > 0, e0, 1.0), np.where(e1 == 0, 0.0, np.inf))
        return {
            "success": (e1 == 0.0).astype(np.float64),
            "fixed_strict": np.where(newly == 0, prop_fixed, 0.0),
            "misplaced": misplaced,
            "energy": energy,
        }

    # ----------------------------------------------------------------- episodes
    def _start(self, idx: np.ndarray) -> None:
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx) == 0:
            return
        dealt = None if self.dealer is None else self.dealer.next(idx).tolist()
        for k, i in enumerate(idx.tolist()):  # once per finished episode: which episode (a draw when training)
            if dealt is not None:
                episode = self.episodes[dealt[k]]
            else:
                rng = self.rngs[i]
                scene_id = self.scene_ids[int(rng.integers(len(self.scene_ids)))]
                episode = sample_episode(scene_id, rng, self.cfg)
            self._load(i, episode)
        self.cursor[idx] += 1
        self.steps[idx] = 0
        self.held[idx] = -1
        self._encode(idx, goal=False)
        self._encode(idx, goal=True)
        self.start_energies[idx] = self._energies()[idx]

    def _load(self, i: int, episode: Episode) -> None:
        self.current[i] = episode
        self.scene[i] = self._scene_index[episode.scene_id]
        self.x[i], self.y[i], self.d[i] = episode.x, episode.y, episode.direction
        self.cells[i] = episode.start_cells
        self.goal_cells[i] = episode.goal_cells
        self.open[i] = episode.start_open
        self.goal_open[i] = episode.goal_open

    # ----------------------------------------------------------------- observations
    def observations(self) -> dict[str, np.ndarray]:
        n, v = self.num_envs, self.v
        gx = self.x[:, None, None] + v + self._ox[self.d]
        gy = self.y[:, None, None] + v + self._oy[self.d]
        r = self._rows[:, None, None]
        see = np.concatenate([self.see[r, gx, gy], self.goal_see[r, gx, gy]])
        enc = np.concatenate([self.enc[r, gx, gy], self.goal_enc[r, gx, gy]])
        enc[~process_vis(see)] = 0
        h = self.held >= 0
        kind = self.kinds[self.scene, np.maximum(self.held, 0)]
        enc[:n, v // 2, v - 1] = np.where(h[:, None], self.kind_enc[kind], np.array(_EMPTY_ENC, dtype=np.uint8))
        enc[n:, v // 2, v - 1] = _EMPTY_ENC
        return {
            "image": enc[:n],
            "goal_image": enc[n:],
            "direction": self.d.copy(),
            "held": np.where(h, 1 + kind, 0).astype(np.int64),
        }

    # ----------------------------------------------------------------- expert
    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) the rearrangement expert's action in the envs of ``mask`` (every env when None;
        -1 elsewhere). A query updates the expert's memory of the episode, as
        ``RearrangementExpert.act`` does: ask only where the expert acts."""
        from ask4help.envs.rearrangement.expert import pose_search

        idx = self._rows if mask is None else np.flatnonzero(mask)
        out = np.full(self.num_envs, -1, dtype=np.int64)
        if len(idx) == 0:
            return out
        walk = self.cell_kind[idx] == EMPTY
        for k, i in enumerate(idx.tolist()):
            dist, first = pose_search(walk[k], int(self.x[i]), int(self.y[i]), int(self.d[i]))
            out[i] = self.expert.decide(self._views[i], walk[k], dist, first)
        return out

    # ----------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> BatchStep:
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if ((a < 0) | (a > DONE)).any():
            raise Ask4HelpError(f"rearrangement actions are 0..{DONE}, got {a[(a < 0) | (a > DONE)][:3].tolist()}")
        rows = self._rows
        self.steps += 1
        before = self._energies().sum(axis=1)
        x, y, d = self.x, self.y, self.d
        fx, fy = x + _DX[d], y + _DY[d]
        front_kind = self.cell_kind[rows, fx, fy]
        front_index = self.cell_index[rows, fx, fy]
        self.d = np.where(a == ROTATE_LEFT, (d - 1) % 4, np.where(a == ROTATE_RIGHT, (d + 1) % 4, d))
        move = (a == MOVE_AHEAD) & (front_kind == EMPTY)
        self.x, self.y = np.where(move, fx, x), np.where(move, fy, y)
        pick = (a == PICKUP) & (self.held < 0) & (front_kind == PICKUPABLE)
        toggle = (a == OPEN_CLOSE) & (front_kind == OPENABLE)
        drop = (a == DROP) & (self.held >= 0)
        changed = pick | toggle
        if pick.any():
            r = rows[pick]
            self.cells[r, front_index[pick]] = -1
            self.held[r] = front_index[pick]
        if toggle.any():
            r = rows[toggle]
            self.open[r, front_index[toggle]] = ~self.open[r, front_index[toggle]]
        if drop.any():
            r = rows[drop]
            dd = d[drop]
            goal = self.goal_cells[r, self.held[r]]
            f0 = np.stack([fx[drop], fy[drop]], axis=1)
            left = np.stack([_DX[(dd - 1) % 4], _DY[(dd - 1) % 4]], axis=1)
            snap = (goal == f0).all(1) | (goal == f0 + left).all(1) | (goal == f0 - left).all(1)
            to_goal = snap & (self.cell_kind[r, goal[:, 0], goal[:, 1]] == EMPTY)
            to_front = ~to_goal & (front_kind[drop] == EMPTY)
            put = to_goal | to_front
            cell = np.where(to_goal[:, None], goal, f0)
            self.cells[r[put], self.held[r[put]]] = cell[put]
            self.held[r[put]] = -1
            changed[r[put]] = True
        if changed.any():
            self._encode(rows[changed], goal=False)
        end = self._energies()
        after = end.sum(axis=1)
        reward = before - after
        terminated = a == DONE
        truncated = ~terminated & (self.steps >= self.max_steps)
        done = terminated | truncated
        reward = np.where(done, reward - after, reward)
        metrics = self._metrics(end)
        success = metrics.pop("success")
        length = self.steps.astype(np.float64)
        nan = np.full(self.num_envs, np.nan)
        final = None
        if done.any():
            final = self.observations()
            self._start(np.flatnonzero(done))
        return BatchStep(
            self.observations(),
            reward,
            terminated,
            truncated,
            success,
            nan,
            length,
            nan.copy(),
            metrics,
            final_obs=final,
        )

    # ----------------------------------------------------------------- exact resume
    _ARRAYS = ("scene", "x", "y", "d", "steps", "cursor", "held", "cells", "open", "start_energies")

    def get_state(self) -> dict:
        """The whole batch as JSON-able data (for exact resume), the expert's memory included."""
        state = {k: getattr(self, k).tolist() for k in self._ARRAYS}
        state["episodes"] = [None if e is None else asdict(e) for e in self.current]
        state["expert"] = [self._memory_state(i) for i in range(self.num_envs)]
        state |= self._deal_state()
        if self.split is not None:
            state["rngs"] = [r.bit_generator.state for r in self.rngs]
        return state

    def set_state(self, state: dict) -> None:
        n = self.num_envs
        if len(state.get("episodes", ())) != n:
            raise Ask4HelpError(
                f"batched rearrangement state holds {len(state.get('episodes', ()))} envs, expected {n}"
            )
        for i, e in enumerate(state["episodes"]):
            if e is not None:
                self._load(i, as_episode(e))
        for k in self._ARRAYS:
            cur = getattr(self, k)
            value = np.asarray(state[k], dtype=cur.dtype)
            if value.shape != cur.shape:
                raise Ask4HelpError(f"batched rearrangement state {k!r} has shape {value.shape}, expected {cur.shape}")
            setattr(self, k, value.copy())
        self._encode(self._rows, goal=False)
        self._encode(self._rows, goal=True)
        for i, m in enumerate(state["expert"]):
            self._set_memory_state(i, m)
        self._set_deal_state(state)
        if self.split is not None:
            for r, s in zip(self.rngs, state["rngs"], strict=True):
                r.bit_generator.state = s

    def _memory_state(self, i: int) -> dict | None:
        m = self.expert._memory.get(id(self._views[i]))
        if m is None:
            return None
        return {
            "episode_id": m.episode_id,
            "last_step": m.last_step,
            "priority": [[k, v] for k, v in m.priority.items()],
            "target": m.target,
            "parking": m.parking,
            "picked_from": None if m.picked_from is None else list(m.picked_from),
        }

    def _set_memory_state(self, i: int, s: dict | None) -> None:
        from ask4help.envs.rearrangement.expert import _Memory

        key = id(self._views[i])
        if s is None:
            self.expert._memory.pop(key, None)
            return
        self.expert._memory[key] = _Memory(
            s["episode_id"],
            int(s["last_step"]),
            {int(k): int(v) for k, v in s["priority"]},
            s["target"],
            bool(s["parking"]),
            None if s["picked_from"] is None else tuple(s["picked_from"]),
        )


__all__ = ["METRIC_KEYS", "BatchedRearrangement"]
