"""Deals: what the envs of an engine play, as tickets dealt to the envs as they start episodes.

A :class:`Deal` is plain data (the episodes, which episode each ticket plays, which envs share a
queue of tickets); a :class:`Dealer` deals it, first come first served, so that no env idles while
a ticket remains; :class:`DealsTickets` is what an engine that plays a deal names (each env's
ticket, and whether it is the ticket's first deal); :class:`RowsDealt` lets an engine that plays
only fixed rows follow a deal. The batched engines (:mod:`ask4help.rl.batched_engine`) and the
reference engine (:mod:`ask4help.help.per_env_engine`) deal; the help loop's lanes
(:mod:`ask4help.evaluation.lanes`) deal every operating point's episodes from one queue.

Written here: a vectorized queue of episodes over env groups with per-key affinity is not what a
library offers (Gymnasium's vector envs reset each env on its own seeds).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from ask4help.errors import Ask4HelpError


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


__all__ = ["Deal", "Dealer", "DealsTickets", "RowsDealt", "as_deal"]
