"""Deals (rl/batched_engine.py): tickets dealt to envs as they finish episodes, in every engine."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.helpers import NaiveHelper
from ask4help.evaluation.lanes import AskPoint, HelperPoint, LanePlan, run_lanes
from ask4help.help.noise import episode_identity
from ask4help.help.runner import run_tickets
from ask4help.help.train import Lanes, make_lane_env
from ask4help.rl.deals import Deal, Dealer
from ask4help.tasks import get_task

from toy_envs import problem

KEYS = ("success", "expert_proportion", "episode_length", "help_requests")


def test_a_shared_group_deals_first_come_first_served_then_replays():
    dealer = Dealer(Deal.shared("abc", [0, 1, 2, 0], num_envs=2))
    assert dealer.next([0, 1]).tolist() == [0, 1]  # at reset, in env order
    assert dealer.next([1]).tolist() == [2]  # env 1 finished first: it takes the next ticket
    assert dealer.next([0]).tolist() == [0] and dealer.ticket.tolist() == [3, 2]
    assert dealer.fresh.tolist() == [True, True]
    assert dealer.next([0, 1]).tolist() == [0, 1]  # every ticket dealt: replays from the first
    assert dealer.ticket.tolist() == [0, 1] and dealer.fresh.tolist() == [False, False]


def test_rows_deal_each_env_its_own_row_whatever_finishes_when():
    dealer = Dealer(Deal.rows([["a", "b"], ["c"], ["d", "e", "f"]]))
    deal = dealer.deal

    def play(idx):
        return [deal.episodes[k] for k in dealer.next(idx)]

    assert play([0, 1, 2]) == ["a", "c", "d"]
    assert play([2]) == ["e"]
    assert play([2, 0, 1]) == ["f", "b", "c"]  # env 1's row had one episode: it plays it again
    assert dealer.fresh.tolist() == [True, False, True]


def test_a_deal_resumes_exactly_from_its_state():
    deal = Deal.shared(list(range(5)), [0, 1, 2, 3, 4, 0, 1], num_envs=3)
    a = Dealer(deal)
    a.next([0, 1, 2])
    a.next([1])
    b = Dealer(deal)
    b.set_state(a.get_state())
    assert a.next([2, 0]).tolist() == b.next([2, 0]).tolist()
    assert a.get_state() == b.get_state()


def test_a_strided_deal_needs_an_episode_per_env():
    with pytest.raises(Ask4HelpError, match="strided deal needs 1 to 2 envs"):
        Deal.strided(["a", "b"], 3)


class _Steps:
    """An ``on_step`` that counts the loop's steps."""

    steps = 0

    def __call__(self, *_):
        self.steps += 1


def _loop(prob, episodes, deal, engine):
    ids = [episode_identity(e, k) for k, e in enumerate(episodes)]
    return make_lane_env(prob, "val", Lanes(deal, [ids[k] for k in deal.ticket_episode], 0), engine=engine)


@pytest.mark.parametrize("engine", ["batched", "reference"])
def test_a_shared_deal_plays_each_ticket_as_fixed_rows_do_in_fewer_steps(shipped_objectnav, engine):
    """The same tickets dealt to whichever env is free, or to fixed envs: each ticket's episode is
    the same, with the same metrics and who-record, and the shared deal's loop takes fewer steps."""
    agent, _, setup = shipped_objectnav
    prob = replace(problem(setup, agent), agent_noise="episode")
    episodes = select_episodes(get_task("objectnav"), "val", limit=24)
    shared = Deal.shared(episodes, range(24), num_envs=4)
    runs = {}
    for name, deal in (("shared", shared), ("rows", shared.as_strided())):
        loop = _loop(prob, episodes, deal, engine)
        counter = _Steps()
        metrics, who = run_tickets(loop, 24, lambda obs, st: np.zeros(4, dtype=np.int64), 5, counter)
        loop.close()
        runs[name] = ([[m[k] for k in KEYS] for m in metrics], who, counter.steps)
    assert runs["shared"][:2] == runs["rows"][:2]
    lengths = [m[2] for m in runs["shared"][0]]
    assert runs["shared"][2] < runs["rows"][2], (runs["shared"][2], runs["rows"][2])
    assert runs["shared"][2] >= sum(lengths) / 4  # four envs cannot play them in less


def test_lanes_of_mixed_helpers_take_each_points_helper_for_its_tickets(shipped_objectnav):
    """Ask4Help points and Naive Helper points in one loop: each ticket decided by its own point,
    as in each point's own loop."""
    agent, policy, setup = shipped_objectnav
    prob = replace(problem(setup, agent), agent_noise="episode")
    episodes = select_episodes(get_task("objectnav"), "val", limit=10)
    points = [
        AskPoint(3, 0.5),
        HelperPoint(lambda: NaiveHelper(0.3)),
        AskPoint(20),
        HelperPoint(lambda: NaiveHelper(0.05)),
    ]
    plan = LanePlan(envs=3, seed=2, engine="batched")
    together = run_lanes(prob, policy, points, episodes, "val", plan)
    for point, (rows, who) in zip(points, together, strict=True):
        ((alone, alone_who),) = run_lanes(prob, policy, [point], episodes, "val", plan)
        assert [[r[k] for k in KEYS] for r in rows] == [[r[k] for k in KEYS] for r in alone]
        assert who == alone_who
    helps = [np.mean([r["expert_proportion"] for r in rows]) for rows, _ in together]
    assert len(set(helps)) == 4


def test_an_engine_that_plays_only_rows_gives_the_same_lanes(shipped_objectnav):
    """A task whose batched engine takes only one episode list per env (``EngineSpec.deals`` False)
    plays the lanes' tickets round-robin, with the same rows."""
    agent, policy, setup = shipped_objectnav
    task = get_task("objectnav")
    rows_only = replace(task, engine=replace(task.engine, deals=False, make=_rows_only(task.engine.make)))
    episodes = select_episodes(task, "val", limit=8)
    points = [AskPoint(5), AskPoint(12, 0.7)]
    plan = LanePlan(envs=2, seed=1, engine="batched")
    dealt = run_lanes(replace(problem(setup, agent), agent_noise="episode"), policy, points, episodes, "val", plan)
    prob = replace(problem(setup, agent), task=rows_only, agent_noise="episode")
    assert run_lanes(prob, policy, points, episodes, "val", plan) == dealt


class _RowsOnly:
    """A batched engine that plays one episode list per env and names no tickets (a user's own)."""

    def __init__(self, engine):
        self._engine = engine

    def __getattr__(self, name):
        if name in ("ticket", "fresh", "deal", "dealer", "deals"):
            raise AttributeError(name)
        return getattr(self._engine, name)


def _rows_only(make):
    def build(split, num_envs, schedule=None):
        if isinstance(schedule, Deal):
            raise AssertionError("this engine takes only rows")
        return _RowsOnly(make(split, num_envs, schedule))

    return build


def test_per_ticket_options_need_an_engine_that_names_tickets(shipped_objectnav):
    agent, _, setup = shipped_objectnav
    from ask4help.help.loop import HelpVectorEnv

    engine = get_task("objectnav").batched_engine("val", 2)  # drawing: no tickets
    with pytest.raises(Ask4HelpError, match="need an engine that plays a Deal"):
        HelpVectorEnv(engine, agent, setup.rewards, setup.loop, fixed_reward_config=(0, 1))


def test_a_dealing_engine_resumes_mid_deal_exactly(shipped_objectnav):
    agent, _, setup = shipped_objectnav
    prob = replace(problem(setup, agent), agent_noise="episode")
    episodes = select_episodes(get_task("objectnav"), "val", limit=12)
    deal = Deal.shared(episodes, range(12), num_envs=3)

    def run(loop, steps):
        out = []
        for k in range(steps):
            obs, _, done, _, _ = loop.step(np.array([k % 2, 0, 1], dtype=np.int64))
            out.append((loop.tickets.tolist(), done.tolist(), obs["beliefs"].tolist()))
        return out

    a = _loop(prob, episodes, deal, "batched")
    a.reset(seed=0)
    run(a, 30)
    state = a.get_state()
    b = _loop(prob, episodes, deal, "batched")
    b.reset(seed=0)
    b.set_state(state)
    assert run(a, 40) == run(b, 40)


def test_a_keyed_deal_keeps_an_env_in_its_scene_while_the_scene_has_tickets():
    deal = Deal.shared(list("abcdef"), range(6), num_envs=2).keyed(["x", "y", "x", "y", "x", "y"])
    dealer = Dealer(deal)
    assert dealer.next([0, 1]).tolist() == [0, 1]
    assert dealer.next([1]).tolist() == [3]  # env 1 was in scene y: the next y, not ticket 2
    assert dealer.next([1]).tolist() == [5]
    assert dealer.next([1]).tolist() == [2]  # no y left: the first undealt ticket
    resumed = Dealer(deal)
    resumed.set_state(dealer.get_state())
    assert dealer.next([0, 1]).tolist() == resumed.next([0, 1]).tolist() == [4, 0]
    assert dealer.fresh.tolist() == [True, False]  # every ticket dealt: env 1 replays the first


def test_per_env_envs_deal_by_scene_with_the_batched_engines_rows(shipped_objectnav):
    """The reference engine's shared deal prefers each env's scene; the rows are the batched engine's."""
    agent, _, setup = shipped_objectnav
    from ask4help.evaluation.evaluate import run_helper_who
    from ask4help.evaluation.helpers import NaiveHelper

    prob = replace(problem(setup, agent), agent_noise="episode")
    episodes = list(get_task("objectnav").episodes("val"))[::12][:20]
    assert len({e.scene_id for e in episodes}) > 2
    loop = make_lane_env(prob, "val", Lanes(Deal.shared(episodes, range(20), 4), None, 0), engine="reference")
    assert loop.engine.deal.ticket_keys == tuple(e.scene_id for e in episodes)
    loop.close()
    rows = {
        e: run_helper_who(prob, NaiveHelper(0.2), episodes, "val", num_envs=4, engine=e)
        for e in ("reference", "batched")
    }
    assert rows["reference"] == rows["batched"]
