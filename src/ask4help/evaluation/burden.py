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
    """``{"idle_share", "wait_share", "ticks"}`` for ``agents`` agents replaying ``traces``."""
    traces = [list(t) for t in traces if len(t)]
    if not traces:
        raise Ask4HelpError("the fleet simulation needs at least one episode with a step")
    if agents < 1:
        raise Ask4HelpError(f"a fleet has at least one agent, got {agents}")
    rng = np.random.default_rng(seed)
    # agent a plays its own seeded list of episodes, the first one its own index's (spread)
    plan = [[a % len(traces), *rng.integers(0, len(traces), episodes_per_agent - 1).tolist()] for a in range(agents)]
    episode = [0] * agents
    step = [0] * agents
    done = [False] * agents
    waiting: deque[int] = deque()
    queued = [False] * agents
    server: int | None = None
    ticks = busy = waits = 0

    def advance(a: int) -> None:
        step[a] += 1
        if step[a] == len(traces[plan[a][episode[a]]]):
            episode[a] += 1
            step[a] = 0
            done[a] = episode[a] == len(plan[a])

    def expert_next(a: int) -> bool:
        return traces[plan[a][episode[a]]][step[a]]

    while not all(done):
        ticks += 1
        for a in range(agents):  # who needs the person for their next step
            if not done[a] and not queued[a] and a != server and expert_next(a):
                queued[a] = True
                waiting.append(a)
        if server is None and waiting:
            server = waiting.popleft()
            queued[server] = False
        served = server
        if served is not None:  # one expert step, and the request stays open until the agent's turn
            busy += 1
            advance(served)
            if done[served] or not expert_next(served):
                server = None
        for a in range(agents):
            if a == served or done[a]:
                continue
            if queued[a]:
                waits += 1
            else:
                advance(a)
    return {"idle_share": 1.0 - busy / ticks, "wait_share": waits / (ticks * agents), "ticks": float(ticks)}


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
