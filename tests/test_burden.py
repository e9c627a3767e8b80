"""The fleet simulation of a person serving several agents, on hand-computed traces."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.burden import idle_shares, simulate_fleet

A, E = False, True  # who takes a step: the agent or the expert


def test_one_agent_leaves_the_person_idle_on_its_own_steps():
    traces = [[A, E, E, A], [A, A, A, A, E, A]]
    sim = simulate_fleet(traces, 1, episodes_per_agent=2, seed=0)  # plays trace 0, then a drawn one
    # every tick is one step of the only agent: idle = own steps / steps, nobody waits
    assert sim["wait_share"] == 0.0
    expected = {8: 1 - 4 / 8, 10: 1 - 3 / 10}  # the drawn second episode: trace 0 again, or trace 1
    assert sim["idle_share"] == pytest.approx(expected[sim["ticks"]])
    one = simulate_fleet([[A, E, E, A]], 1, episodes_per_agent=3)
    assert one["ticks"] == 12 and one["idle_share"] == pytest.approx(0.5)


def test_two_agents_that_always_need_help_keep_the_person_busy_and_wait_in_turn():
    sim = simulate_fleet([[E, E, E]], 2, episodes_per_agent=1)
    # agent 0 is served for 3 ticks while agent 1 waits, then agent 1 for 3 ticks
    assert sim["ticks"] == 6 and sim["idle_share"] == 0.0
    assert sim["wait_share"] == pytest.approx(3 / 12)


def test_a_second_agent_fills_the_persons_idle_time():
    traces = [[A, A, A, E]]
    one, two = simulate_fleet(traces, 1, 4)["idle_share"], simulate_fleet(traces, 2, 4)["idle_share"]
    assert one == pytest.approx(0.75) and two < one
    shares = idle_shares(traces, (1, 2))
    assert shares["idle_share_1"] == pytest.approx(one) and set(shares) == {
        "idle_share_1",
        "wait_share_1",
        "idle_share_2",
        "wait_share_2",
    }


def test_no_episodes_is_refused():
    with pytest.raises(Ask4HelpError, match="at least one episode"):
        simulate_fleet([], 2)


def _tick_by_tick(
    traces: Sequence[Sequence[bool]], agents: int, episodes_per_agent: int = 20, seed: int = 0
) -> dict[str, float]:
    """The simulation as the module docstring states it, one tick at a time."""
    traces = [list(t) for t in traces if len(t)]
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


@pytest.mark.parametrize("agents", [1, 2, 3, 8])
def test_the_counts_are_those_of_a_tick_by_tick_replay(agents):
    """Ticks between events are counted at once: the same idle and wait shares, bit for bit, as a
    replay one tick at a time, on random records (help from none to every step, empty ones too)."""
    rng = np.random.default_rng(agents)
    for trial in range(40):
        p = rng.choice([0.0, 0.05, 0.3, 0.8, 1.0])
        traces = [list(rng.random(rng.integers(0, 30)) < p) for _ in range(rng.integers(1, 6))]
        if not any(traces):
            traces.append([bool(rng.random() < p)])
        for seed in (0, trial):
            assert simulate_fleet(traces, agents, 7, seed) == _tick_by_tick(traces, agents, 7, seed)
