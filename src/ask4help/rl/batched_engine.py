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

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from ask4help.errors import Ask4HelpError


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


@dataclass(frozen=True)
class Deal:
    """What the envs of an engine play, as *tickets* dealt to the envs as they start episodes.

    Ticket ``t`` plays ``episodes[ticket_episode[t]]`` (an episode, or a reset seed of the split where
    the engine takes them). Env ``i`` belongs to group ``env_group[i]``; the envs of a group take the
    group's tickets (``group_tickets[g]``, in that order) first come, first served: at reset, in env
    order; afterwards, whichever env of the group starts an episode next (several at one step: in env
    order). A group that has dealt all its tickets deals them again from its first (a replay:
    ``Dealer.fresh`` is False), so its envs keep playing while other groups finish.

    * :meth:`rows`: one group per env, env ``i`` playing its row in order (cycling): the schedule of
      one episode list per env, where the deal does not depend on when envs finish;
    * :meth:`shared`: one group over every env: an env that finishes takes the next ticket, so no env
      idles while tickets remain (evaluation lanes: :mod:`ask4help.evaluation.lanes`).

    With ``ticket_keys`` (:meth:`keyed`) an env takes the group's first undealt ticket whose key is
    its last ticket's, where one is left, else the group's first undealt ticket: an env whose scene
    is costly to load (a 3D house) stays in its scene while the scene has tickets.

    Written by hand: a first-come-first-served queue per group over a batch's rows, with its state
    for exact resume, is a few lines no queue library offers in this shape."""

    episodes: tuple
    ticket_episode: tuple[int, ...]
    env_group: tuple[int, ...]
    group_tickets: tuple[tuple[int, ...], ...]
    ticket_keys: tuple | None = None  # per ticket: what an env prefers to play next (e.g. the scene it is in)

    @property
    def num_envs(self) -> int:
        return len(self.env_group)

    @property
    def num_tickets(self) -> int:
        return len(self.ticket_episode)

    @property
    def one_env_per_group(self) -> bool:
        """Whether every group is one env (the deal then does not depend on when envs finish)."""
        return len(self.group_tickets) == len(self.env_group)

    @classmethod
    def rows(cls, rows) -> Deal:
        """Env ``i`` plays ``rows[i]`` in order, cycling; tickets are numbered row after row."""
        rows = [list(r) for r in rows]
        if not rows or not all(rows):
            raise Ask4HelpError("a schedule needs one non-empty episode list per env")
        starts = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).tolist()
        flat = tuple(e for r in rows for e in r)
        groups = tuple(tuple(range(starts[i], starts[i + 1])) for i in range(len(rows)))
        return cls(flat, tuple(range(len(flat))), tuple(range(len(rows))), groups)

    @classmethod
    def strided(cls, episodes, num_envs: int) -> Deal:
        """Ticket ``t`` plays ``episodes[t]``; env ``i`` plays tickets ``i, i + N, i + 2N, ...`` (its
        own group: ``episodes[i::N]`` in order, cycling)."""
        n = len(episodes)
        if num_envs < 1 or n < num_envs:
            raise Ask4HelpError(f"a strided deal needs 1 to {n} envs for {n} episodes, got {num_envs}")
        groups = tuple(tuple(range(i, n, num_envs)) for i in range(num_envs))
        return cls(tuple(episodes), tuple(range(n)), tuple(range(num_envs)), groups)

    def keyed(self, keys) -> Deal:
        """This deal with a key per ticket (``keys[t]``; see the class docstring)."""
        keys = tuple(keys)
        if len(keys) != self.num_tickets:
            raise Ask4HelpError(f"a deal's keys need one per ticket ({self.num_tickets}), got {len(keys)}")
        return replace(self, ticket_keys=keys)

    def as_strided(self, num_envs: int | None = None) -> Deal:
        """The same tickets dealt round-robin, env ``i`` its own group of tickets ``i::N`` (``N``:
        ``num_envs``, or this deal's): what an engine that plays only fixed rows can play. Each
        ticket's episode is the same; only which env plays it, and when, differs."""
        n = self.num_envs if num_envs is None else int(num_envs)
        n = max(1, min(n, self.num_tickets))
        groups = tuple(tuple(range(i, self.num_tickets, n)) for i in range(n))
        return Deal(self.episodes, self.ticket_episode, tuple(range(n)), groups, self.ticket_keys)

    def as_rows(self) -> list[list]:
        """One episode list per env (a deal of one env per group: what it plays, in order)."""
        if not self.one_env_per_group:
            raise Ask4HelpError("only a deal of one env per group is a schedule of rows (Deal.as_strided)")
        group = {g: i for i, g in enumerate(self.env_group)}
        rows = [None] * self.num_envs
        for g, tickets in enumerate(self.group_tickets):
            rows[group[g]] = [self.episodes[self.ticket_episode[t]] for t in tickets]
        return rows

    @classmethod
    def shared(cls, episodes, ticket_episode, num_envs: int) -> Deal:
        """Every one of ``num_envs`` envs takes the next of the tickets ``ticket_episode`` (indices into
        ``episodes``) when it starts an episode."""
        if num_envs < 1 or not len(ticket_episode):
            raise Ask4HelpError("a shared deal needs at least one env and one ticket")
        tickets = tuple(int(k) for k in ticket_episode)
        return cls(tuple(episodes), tickets, (0,) * int(num_envs), (tuple(range(len(tickets))),))


def as_deal(schedule) -> Deal:
    """A schedule as a :class:`Deal`: one already, or one episode list per env (:meth:`Deal.rows`)."""
    return schedule if isinstance(schedule, Deal) else Deal.rows(schedule)


class Dealer:
    """A :class:`Deal` being dealt: :meth:`next` gives the envs that start an episode their tickets."""

    def __init__(self, deal: Deal):
        self.deal = deal
        self._group = np.asarray(deal.env_group, dtype=np.int64)
        lengths = np.array([len(t) for t in deal.group_tickets], dtype=np.int64)
        self._flat = np.concatenate([np.asarray(t, dtype=np.int64) for t in deal.group_tickets])
        self._start, self._len = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64), lengths
        self._episode = np.asarray(deal.ticket_episode, dtype=np.int64)
        self.position = np.zeros(len(lengths), dtype=np.int64)  # tickets each group has dealt
        self.ticket = np.full(deal.num_envs, -1, dtype=np.int64)  # each env's current ticket
        self.fresh = np.zeros(deal.num_envs, dtype=bool)  # whether it is the ticket's first deal
        self._keys = deal.ticket_keys
        if self._keys is not None:
            self._dealt = [np.zeros(n, dtype=bool) for n in lengths.tolist()]  # per group, by place
            self._index_keys()

    def _index_keys(self) -> None:
        """Per group: each key's undealt places in order, and the first undealt place."""
        self._by_key: list[dict] = []
        for g, tickets in enumerate(self.deal.group_tickets):
            by_key: dict = {}
            for place, t in enumerate(tickets):
                if not self._dealt[g][place]:
                    by_key.setdefault(self._keys[t], deque()).append(place)
            self._by_key.append(by_key)
        self._first = [int(np.argmin(d)) if not d.all() else len(d) for d in self._dealt]

    def reset(self) -> None:
        self.position[:] = 0
        self.ticket[:] = -1
        if self._keys is not None:
            for d in self._dealt:
                d[:] = False
            self._index_keys()

    def next(self, idx: np.ndarray) -> np.ndarray:
        """Envs ``idx`` (in that order) take their groups' next tickets; returns the episode index
        (into ``deal.episodes``) each plays."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if self._keys is not None:
            for i in idx.tolist():
                self._next_keyed(i)
            return self._episode[self.ticket[idx]]
        g = self._group[idx]
        order = np.argsort(g, kind="stable")  # an env's rank among the envs of its group in idx
        sorted_g = g[order]
        first = np.searchsorted(sorted_g, sorted_g, side="left")
        rank = np.empty(len(idx), dtype=np.int64)
        rank[order] = np.arange(len(idx)) - first
        pos = self.position[g] + rank
        np.add.at(self.position, g, 1)
        self.ticket[idx] = self._flat[self._start[g] + pos % self._len[g]]
        self.fresh[idx] = pos < self._len[g]
        return self._episode[self.ticket[idx]]

    def _next_keyed(self, i: int) -> None:
        """Env ``i`` takes its group's first undealt ticket of its last ticket's key, else the first
        undealt one; once all are dealt, they are dealt again in order (replays)."""
        g = int(self._group[i])
        tickets, dealt, n = self.deal.group_tickets[g], self._dealt[g], int(self._len[g])
        pos = int(self.position[g])
        self.position[g] += 1
        if pos >= n:
            self.ticket[i], self.fresh[i] = tickets[(pos - n) % n], False
            return
        place = None
        queue = self._by_key[g].get(self._keys[self.ticket[i]]) if self.ticket[i] >= 0 else None
        while queue:
            p = queue.popleft()
            if not dealt[p]:
                place = p
                break
        if place is None:
            while dealt[self._first[g]]:
                self._first[g] += 1
            place = self._first[g]
        dealt[place] = True
        self.ticket[i], self.fresh[i] = tickets[place], True

    def resume_rows(self, started: np.ndarray) -> None:
        """A deal of one env per group, each env having started ``started[i]`` episodes."""
        g = self._group
        self.position[g] = started
        last = np.maximum(started - 1, 0)
        self.ticket[:] = self._flat[self._start[g] + last % self._len[g]]
        self.fresh[:] = last < self._len[g]

    def get_state(self) -> dict:
        state = {"position": self.position.tolist(), "ticket": self.ticket.tolist(), "fresh": self.fresh.tolist()}
        if self._keys is not None:
            state["dealt"] = [np.flatnonzero(d).tolist() for d in self._dealt]
        return state

    def set_state(self, state: dict) -> None:
        self.position = np.array(state["position"], dtype=np.int64)
        self.ticket = np.array(state["ticket"], dtype=np.int64)
        self.fresh = np.array(state["fresh"], dtype=bool)
        if self._keys is not None:
            for d, places in zip(self._dealt, state["dealt"], strict=True):
                d[:] = False
                d[places] = True
            self._index_keys()


def schedule_entry(entry, split: str | None, of_seed, as_episode, engine: str):
    """A schedule's entry as an episode: an int is a reset seed of ``split``, played as the task's
    env's ``reset(seed=entry)`` would (``of_seed(split, seed)``); anything else goes through
    ``as_episode``. ``engine`` names the engine in the error for a seed without a split."""
    if isinstance(entry, (int, np.integer)) and not isinstance(entry, bool):
        if split is None:
            raise Ask4HelpError(f"{engine} plays reset seeds only with the split they draw from")
        return of_seed(split, int(entry))
    return as_episode(entry)


class DealsTickets:
    """What an engine that plays a :class:`Deal` names, from its ``dealer`` (None: the envs draw
    or pick their own episodes): each env's ticket and whether it is the ticket's first deal."""

    deals = True  # it takes a Deal as its schedule and names each env's ticket

    @property
    def ticket(self) -> np.ndarray | None:
        """(N,) each env's ticket of its deal (None without one)."""
        return None if self.dealer is None else self.dealer.ticket.copy()

    @property
    def fresh(self) -> np.ndarray | None:
        """(N,) whether each env's ticket is dealt for the first time (None without a deal)."""
        return None if self.dealer is None else self.dealer.fresh.copy()


class RowsDealt(DealsTickets):
    """An engine that plays only fixed rows (a schedule of one episode list per env: a user task's
    own batched engine), playing ``deal.as_rows()``, with the tickets of ``deal`` named as a dealing
    engine names them: a deal of one env per group does not depend on when envs finish, so a
    :class:`Dealer` beside the engine follows it exactly (at reset, at every episode end, at every
    restart). Everything else is the engine's."""

    def __init__(self, engine, deal: Deal):
        if not deal.one_env_per_group:
            raise Ask4HelpError("an engine that plays rows follows only a deal of one env per group")
        self._engine, self.deal, self.dealer = engine, deal, Dealer(deal)

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def reset(self, seed: int | None = None):
        obs = self._engine.reset(seed=seed)
        self.dealer.reset()
        self.dealer.next(np.arange(self.deal.num_envs))
        return obs

    def step(self, actions):
        out = self._engine.step(actions)
        done = np.flatnonzero(out.terminated | out.truncated)
        if len(done):
            self.dealer.next(done)
        return out

    def restart(self, idx):
        self._engine.restart(idx)
        self.dealer.next(np.asarray(idx, dtype=np.int64))

    def get_state(self) -> dict:
        return {"engine": self._engine.get_state(), "deal": self.dealer.get_state()}

    def set_state(self, state: dict) -> None:
        self._engine.set_state(state["engine"])
        self.dealer.set_state(state["deal"])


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
