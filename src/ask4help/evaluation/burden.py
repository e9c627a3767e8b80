"""What a person serving several agents at once would live through: a short queue simulation.

A person who answers help requests for ``K`` agents (Fleet-DAgger's setting) is busy only while
some agent needs them. :func:`idle_share` replays measured episodes (each episode's per-step
record of who acted, from an evaluation) on ``K`` agents that run side by side, one step per
tick each:

- an agent whose next step is its own takes it;
- an agent whose next step is the expert's joins the queue and waits (it does not move);
- the person serves the agent at the head of the queue (in the same tick when nobody is ahead of
  it) one expert step per tick, and keeps serving it until its next step is its own again (a
  request is answered in one go);
- an agent that ends an episode starts the next one, drawn from the measured episodes by seed.

The idle share is the fraction of ticks in which the person serves nobody. With one agent it is
the share of all steps that are the agent's own (1 - expert steps / steps); with more agents the
person's time fills up, and agents start to wait (``wait_share``: the fraction of agent-ticks
spent waiting for the person).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from ask4help.errors import Ask4HelpError

FLEETS = (1, 2, 4, 8)


def simulate_fleet(
    traces: Sequence[Sequence[bool]], agents: int, episodes_per_agent: int = 20, seed: int = 0
) -> dict[str, float]:
    """``{"idle_share", "wait_share", "ticks"}`` for ``agents`` agents replaying ``traces``.

    An agent's episodes follow one another, so its life is one sequence of steps (its planned
    episodes' records, end to end). Between two events (an agent reaching a step of the expert's,
    the person's current agent reaching one of its own, an agent finishing) every tick is alike,
    so those ticks are counted at once; the counts are those of a tick-by-tick replay."""
    traces = [list(t) for t in traces if len(t)]
    if not traces:
        raise Ask4HelpError("the fleet simulation needs at least one episode with a step")
    if agents < 1:
        raise Ask4HelpError(f"a fleet has at least one agent, got {agents}")
    rng = np.random.default_rng(seed)
    # agent a plays its own seeded list of episodes, the first one its own index's (spread)
    plan = [[a % len(traces), *rng.integers(0, len(traces), episodes_per_agent - 1).tolist()] for a in range(agents)]
    arrays = [np.concatenate([np.asarray(traces[e], dtype=bool) for e in p]) for p in plan]
    runs = [_runs(life).tolist() for life in arrays]  # steps from each position to the end of its run of equals
    lives = [life.tolist() for life in arrays]
    end = [len(life) for life in lives]
    pos = [0] * agents
    waiting: deque[int] = deque()
    queued = [False] * agents
    server: int | None = None
    ticks = busy = waits = 0
    live = set(range(agents))  # agents not done
    while live:
        for a in sorted(live):  # who needs the person for their next step
            if not queued[a] and a != server and lives[a][pos[a]]:
                queued[a] = True
                waiting.append(a)
        if server is None and waiting:
            server = waiting.popleft()
            queued[server] = False
        free = [a for a in live if a != server and not queued[a]]
        # every free agent is at a step of its own: nothing changes for the shortest of the runs
        # ahead (the free agents' own steps, the served agent's expert steps)
        spans = [runs[a][pos[a]] for a in free]
        if server is not None:
            spans.append(runs[server][pos[server]])
        span = min(spans)
        ticks += span
        waits += span * len(waiting)
        if server is not None:
            busy += span
            pos[server] += span
            if pos[server] == end[server] or not lives[server][pos[server]]:
                server = None
        for a in free:
            pos[a] += span
        live = {a for a in live if pos[a] < end[a]}
    return {"idle_share": 1.0 - busy / ticks, "wait_share": waits / (ticks * agents), "ticks": float(ticks)}


def _runs(life: np.ndarray) -> np.ndarray:
    """(N,) for each position, how many steps from it share its value, up to the next change or the end."""
    n = len(life)
    change = np.flatnonzero(life[1:] != life[:-1]) + 1  # where a new run starts
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [n]])
    which = np.repeat(np.arange(len(starts)), stops - starts)
    return stops[which] - np.arange(n)


def idle_shares(traces: Sequence[Sequence[bool]], fleets: Sequence[int] = FLEETS, seed: int = 0) -> dict[str, float]:
    """``idle_share_<K>`` and ``wait_share_<K>`` for each fleet size ``K``."""
    out: dict[str, float] = {}
    for k in fleets:
        sim = simulate_fleet(traces, k, seed=seed)
        out[f"idle_share_{k}"] = sim["idle_share"]
        out[f"wait_share_{k}"] = sim["wait_share"]
    return out


BURDEN_FLEET_KEYS = tuple(f"{m}_{k}" for k in FLEETS for m in ("idle_share", "wait_share"))

__all__ = ["BURDEN_FLEET_KEYS", "FLEETS", "idle_shares", "simulate_fleet"]
