"""What a batched task engine offers the help loop (:mod:`ask4help.help.loop`).

A batched engine holds every env of a run as rows of arrays and steps them all at once (ObjectNav's
is :class:`~ask4help.envs.objectnav.batched.BatchedObjectNav`, objectnav3d's
:class:`~ask4help.envs.objectnav3d.batched.BatchedObjectNav3D`, both on :class:`PoseTableEngine`,
rearrangement's :class:`~ask4help.envs.rearrangement.batched.BatchedRearrangement`). A task offers one through
``Task.engine`` (an ``EngineSpec``); the help loop and training then run with no Python per env step.
Everything is a NumPy array over the ``num_envs`` envs. A task without one runs through the generic
:class:`~ask4help.help.per_env_engine.PerEnvEngine` over its per-env envs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ask4help.errors import Ask4HelpError
from ask4help.rl.deals import Deal, Dealer, DealsTickets, as_deal


@dataclass
class BatchStep:
    """One batched step (arrays over the N envs)."""

    obs: dict[str, np.ndarray]  # after autoreset: the next episode's first observation where done
    reward: np.ndarray  # float64: the task's own reward of the step
    terminated: np.ndarray
    truncated: np.ndarray
    # metrics of the episodes that ended here (valid where terminated | truncated); episode_length
    # and dist_to_target are given for every env (the steps taken, the distance after this step).
    # A task without a single shortest path or target distance (rearrangement) gives NaN there
    success: np.ndarray
    spl: np.ndarray
    episode_length: np.ndarray
    dist_to_target: np.ndarray
    # the task's own episode metrics (its ``Task.metric_keys``, the engine's ``metric_keys``), float64,
    # given for every env: the values after this step (the help loop reads them where an episode ends
    # or is cut by its step limit, as a per-env env's ``episode_metrics()`` gives them then)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    # the observations every env saw before the autoreset (rows valid where terminated | truncated),
    # for a trainer that bootstraps a truncated episode from V(final observation); None when no
    # episode ended at this step
    final_obs: dict[str, np.ndarray] | None = None


class BatchedEngine(Protocol):
    """The batched env contract. Episodes autoreset inside :meth:`step` (SAME_STEP).

    Optional, for an engine whose observation is fixed by a small integer (a static world: pose and
    target): ``num_observation_ids``, ``observation_ids() -> (N,)`` and ``observations_of(ids) ->
    dict`` with ``observations_of(observation_ids()) == observations()``. The batched help loop then
    looks the frozen agent's encoder features up per id (:mod:`ask4help.agents.feature_cache`)."""

    num_envs: int
    num_actions: int
    max_steps: int  # the episode step limit (the help loop's horizon for its elapsed-time input)
    metric_keys: tuple[str, ...]  # the keys of BatchStep.metrics (the task's own metrics; may be empty)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start every env's first episode; returns the observations (N, ...)."""

    def step(self, actions: np.ndarray) -> BatchStep: ...

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) the task expert's action in the current state of the envs of ``mask`` (every env
        when None; any value elsewhere). An expert with a memory (rearrangement's) remembers each
        query, as it does on a per-env env: the help loop asks only where the expert acts."""

    def observations(self) -> dict[str, np.ndarray]: ...

    def restart(self, idx: np.ndarray) -> None:
        """Envs ``idx`` abandon their episode and start their next one."""

    def get_state(self) -> dict: ...

    def set_state(self, state: dict) -> None: ...


def schedule_entry(entry, split: str | None, of_seed, as_episode, engine: str):
    """A schedule's entry as an episode: an int is a reset seed of ``split``, played as the task's
    env's ``reset(seed=entry)`` would (``of_seed(split, seed)``); anything else goes through
    ``as_episode``. ``engine`` names the engine in the error for a seed without a split."""
    if isinstance(entry, (int, np.integer)) and not isinstance(entry, bool):
        if split is None:
            raise Ask4HelpError(f"{engine} plays reset seeds only with the split they draw from")
        return of_seed(split, int(entry))
    return as_episode(entry)


class ScheduledEngine(DealsTickets):
    """``reset`` and ``restart`` of an engine whose envs play a :class:`Deal` (or a schedule of one
    episode list per env, :meth:`Deal.rows`) or draw from a split with one generator per env. The
    engine provides ``split`` (None when it plays a deal), ``rngs``, ``cursor`` (the episodes each
    env has started), ``_rows`` (every env's index), ``_start(idx)`` (envs ``idx`` start their next
    episode; an engine playing a deal takes them from ``self.dealer``) and ``observations()``."""

    def _init_source(self, episodes, split: str | None, num_envs: int | None, cfg) -> None:
        """Check what the envs play, in one line naming the engine: ``episodes`` (a :class:`Deal`, or
        one non-empty list per env; reset seeds of ``split`` where the engine takes them) or draws
        from ``split`` on ``num_envs`` envs. Sets ``cfg``, ``max_steps``, ``split`` (None: plays its
        deal), ``deal`` and ``dealer`` (None when drawing) and ``num_envs``."""
        name = type(self).__name__
        if episodes is None and split is None:
            raise Ask4HelpError(f"{name} needs either a schedule of episodes or a split to draw them from")
        if episodes is not None and not isinstance(episodes, Deal) and (not episodes or not all(episodes)):
            raise Ask4HelpError(f"{name} needs one non-empty episode list per env")
        if episodes is None and (num_envs is None or num_envs < 1):
            raise Ask4HelpError(f"{name} drawing from a split needs num_envs >= 1")
        self.cfg, self.max_steps = cfg, cfg.max_steps
        self.split = None if episodes is not None else split
        self.deal = None if episodes is None else as_deal(episodes)
        self.dealer = None if self.deal is None else Dealer(self.deal)
        self.num_envs = self.deal.num_envs if self.deal is not None else int(num_envs)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Every env starts the first episode of its deal; drawing from a split, env i's
        generator is first seeded with ``seed + i`` (when a seed is given)."""
        if self.split is not None and seed is not None:
            from gymnasium.utils.seeding import np_random

            self.rngs = [np_random(seed + i)[0] for i in range(self.num_envs)]
        self.cursor[:] = 0
        if self.dealer is not None:
            self.dealer.reset()
        self._start(self._rows)
        return self.observations()

    def restart(self, idx: np.ndarray) -> None:
        """Envs ``idx`` leave their episode and start their next one (an episode cut from outside,
        e.g. by the help loop's step limit)."""
        self._start(np.asarray(idx, dtype=np.int64))

    def _deal_state(self) -> dict:
        return {} if self.dealer is None else {"deal": self.dealer.get_state()}

    def _set_deal_state(self, state: dict) -> None:
        if self.dealer is None:
            return
        if "deal" in state:
            self.dealer.set_state(state["deal"])
        elif self.deal.one_env_per_group:  # a state saved before deals: each env's cursor is its place in its row
            self.dealer.resume_rows(np.asarray(self.cursor, dtype=np.int64))


class PoseTableEngine(ScheduledEngine):
    """What the static-world engines share (ObjectNav's and objectnav3d's): an env's state is a
    pose index into tables concatenated over the run's scenes and its episode's target, so
    episodes, state, the expert and the step are the same array code. A subclass builds the tables
    ``next_pose`` (P, 3), ``dist`` and ``expert`` (categories, P), ``cfg`` (``reward``,
    ``max_steps``), the schedule (:meth:`_set_schedule`) or the draw tables ``_scene_categories``
    and ``_start_poses`` (per scene, per category: the start poses in the order the per-env env
    draws them), and provides ``observations()``, ``_is_success(pose)`` ((N,) bool: a success pose
    of each env's target) and ``distance_to_target()`` ((N,) float: the episode's metric)."""

    _STATE = ("cursor", "episode", "pose", "target", "lstar", "steps")
    num_actions = 4  # MoveAhead, RotateLeft, RotateRight, End
    END = 3

    def _init_state(self, n: int) -> None:
        self.cursor = np.zeros(n, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)  # each env's episode: its index in the deal's episodes
        self.pose = np.zeros(n, dtype=np.int64)
        self.target = np.zeros(n, dtype=np.int64)
        self.lstar = np.zeros(n, dtype=np.int64)  # the episode's shortest path length (End included)
        self.steps = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)

    def _set_schedule(self, episodes, start_pose, category, length) -> None:
        """The episodes of the deal (``episodes``: ``self.deal.episodes``, resolved) as arrays: global
        start pose, target and L* of each (the functions of an episode)."""
        self.ep_pose = np.array([start_pose(e) for e in episodes], dtype=np.int64)
        self.ep_cat = np.array([category(e) for e in episodes], dtype=np.int64)
        self.ep_len = np.array([length(e) for e in episodes], dtype=np.int64)

    def _start(self, idx: np.ndarray) -> None:
        if self.split is None:
            ep = self.dealer.next(idx)
            self.episode[idx] = ep
            self.pose[idx] = self.ep_pose[ep]
            self.target[idx] = self.ep_cat[ep]
            self.lstar[idx] = self.ep_len[ep]
        else:
            for i in np.asarray(idx).tolist():  # once per finished episode: the per-env env's draws
                rng = self.rngs[i]
                s = int(rng.integers(len(self._scene_categories)))
                cats = self._scene_categories[s]
                c = int(cats[int(rng.integers(len(cats)))])
                starts = self._start_poses[s][c]
                p = int(starts[int(rng.integers(len(starts)))])
                self.pose[i], self.target[i], self.lstar[i] = p, c, self.dist[c, p] + 1
        self.cursor[idx] += 1
        self.steps[idx] = 0

    def get_state(self) -> dict:
        """The whole batch as JSON-able data (for exact resume)."""
        state = {k: getattr(self, k).tolist() for k in self._STATE} | self._deal_state()
        if self.split is not None:
            state["rngs"] = [r.bit_generator.state for r in self.rngs]
        return state

    def set_state(self, state: dict) -> None:
        for k in self._STATE:
            value = np.asarray(state[k], dtype=np.int64)
            if value.shape != (self.num_envs,):
                raise Ask4HelpError(
                    f"batched {self.name} state {k!r} has shape {value.shape}, expected ({self.num_envs},)"
                )
            setattr(self, k, value.copy())
        self._set_deal_state(state)
        if self.split is not None:
            for r, s in zip(self.rngs, state["rngs"], strict=True):
                r.bit_generator.state = s

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) the shortest-path expert's action in every env (a table lookup; it has no memory,
        so ``mask`` changes nothing)."""
        return self.expert[self.target, self.pose]

    def step(self, actions: np.ndarray) -> BatchStep:
        end_action = self.END
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if ((a < 0) | (a > end_action)).any():
            raise Ask4HelpError(
                f"{self.name} actions are 0..{end_action}, got {a[(a < 0) | (a > end_action)][:3].tolist()}"
            )
        r = self.cfg.reward
        self.steps += 1
        end = a == end_action
        success = end & self._is_success(self.pose)
        before = self.dist[self.target, self.pose]
        moved = self.next_pose[self.pose, np.minimum(a, end_action - 1)]
        self.pose = np.where(end, self.pose, moved)
        after = self.dist[self.target, self.pose]
        # the per-env env's float64 operations in its order
        reward = np.full(self.num_envs, r.step_penalty, dtype=np.float64)
        reward = np.where(
            end,
            reward + np.where(success, r.success_reward, r.failed_end_penalty),
            reward + r.shaping_weight * (before - after).astype(np.float64),
        )
        truncated = ~end & (self.steps >= self.cfg.max_steps)
        done = end | truncated
        length = self.steps.copy()
        lstar = self.lstar.copy()
        spl = np.where(success, lstar / np.maximum(length, lstar), 0.0)
        dist = np.asarray(self.distance_to_target(), dtype=np.float64).copy()
        final = None
        if done.any():
            final = self.observations()
            self._start(np.flatnonzero(done))
        return BatchStep(
            self.observations(), reward, end, truncated, success, spl, length.astype(np.float64), dist, final_obs=final
        )


__all__ = ["BatchStep", "BatchedEngine", "PoseTableEngine", "ScheduledEngine"]
