"""The fleet simulation of a person serving several agents, on hand-computed traces."""

from __future__ import annotations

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
