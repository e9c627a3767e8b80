"""The hindsight takeover oracle on hand-made episodes: a corridor of G cells, an expert that walks
right and calls Done, and scripted agents whose failures happen at known steps."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ask4help import Task
from ask4help.agents.base import AgentStep, FrozenAgent
from ask4help.config import HelpLoopConfig
from ask4help.evaluation.oracle import FRACTIONS, frontier, oracle_points, trace_episode
from ask4help.help.train import HelpSetup

from toy_envs import DONE, RIGHT, STAY, BareCorridor, Corridor, G, H, WalkRight, problem


class Scripted(FrozenAgent):
    """Walks right until cell ``stop`` then calls Done there (``stop=None``: stays forever)."""

    def __init__(self, stop: int | None):
        super().__init__()
        self.stop, self.num_actions, self.belief_size = stop, 3, 2

    def initial_state(self, b):
        return torch.zeros(1, b, 2)

    def step(self, obs, state, episode_start):
        pos = obs["pos"][:, 0]
        logits = torch.full((len(pos), 3), -30.0)
        if self.stop is None:
            logits[:, STAY] = 30.0
        else:
            logits[torch.arange(len(pos)), torch.where(pos >= self.stop, DONE, RIGHT)] = 30.0
        return AgentStep(logits, state, torch.zeros(len(pos), 2))


TASK = Task(
    name="oracle-corridor", make_env=lambda split, seed: Corridor(), make_expert=WalkRight, splits=("train-ask", "val")
)
SETUP = HelpSetup(task="oracle-corridor", loop=HelpLoopConfig(progress_obs=False, action_obs=False))


@pytest.fixture(autouse=True)
def _registered():
    from ask4help.tasks import get_task

    get_task(TASK)


def test_a_wrong_end_at_a_known_step_is_taken_over_just_before_it():
    # the agent walks to cell 2 (2 steps) and calls Done there at step 3: a failure
    ep = trace_episode(problem(SETUP, Scripted(stop=2)), 0, 0, "val")
    assert ep.alone["success"] == 0.0 and ep.alone["episode_length"] == 3
    # the cheapest takeover: after the 2 good steps, the expert walks 4 cells and calls Done
    assert ep.takeover_step == 2
    assert ep.rescued["success"] == 1.0 and ep.rescued["expert_actions"] == 5 and ep.rescued["episode_length"] == 7
    assert ep.rescued["expert_proportion"] == pytest.approx(5 / 7)
    assert ep.rescued["spl"] == pytest.approx(1.0)  # 7 actions is the shortest path


def test_a_time_out_is_taken_over_at_the_last_step_that_still_leaves_the_expert_time():
    ep = trace_episode(problem(SETUP, Scripted(stop=None)), 0, 0, "val")
    assert ep.alone["success"] == 0.0 and ep.alone["episode_length"] == H
    # the expert needs G + 1 = 7 steps; the latest start that fits in H = 20 steps is t = 13
    assert ep.takeover_step == H - (G + 1)
    assert ep.rescued["expert_proportion"] == pytest.approx(7 / 20)
    # by expert steps every start costs 7: the first is kept
    by_steps = trace_episode(problem(SETUP, Scripted(stop=None)), 0, 0, "val", objective="steps")
    assert by_steps.takeover_step == 0 and by_steps.rescued["expert_actions"] == 7


def test_an_agent_that_succeeds_costs_nothing():
    ep = trace_episode(problem(SETUP, Scripted(stop=G)), 0, 0, "val")
    assert ep.alone["success"] == 1.0 and ep.rescued is None and ep.cost == 0.0


def test_the_frontier_rescues_the_cheapest_failures_first():
    traced = [trace_episode(problem(SETUP, Scripted(stop=s)), 0, 0, "val") for s in (G, 2, None, 5)]
    costs = sorted(e.cost for e in traced if e.cost > 0)
    assert costs == pytest.approx([2 / 7, 7 / 20, 5 / 7])  # stop=5, the time-out, stop=2
    rows = frontier(traced, fractions=(0.0, 1 / 3, 2 / 3, 1.0))
    assert [r["success"] for r in rows] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    # cheapest first: stop=5 (2/7), then the time-out (7/20), then stop=2 (5/7)
    assert [r["expert_proportion"] for r in rows] == pytest.approx(
        [0.0, 2 / 7 / 4, (2 / 7 + 7 / 20) / 4, (2 / 7 + 7 / 20 + 5 / 7) / 4]
    )


def test_oracle_points_are_results_rows():
    rows = oracle_points(problem(SETUP, Scripted(stop=2)), [0, 1, 2], "val", repeats=2)
    assert [r["param"] for r in rows] == list(FRACTIONS) and all(r["method"] == "oracle" for r in rows)
    assert rows[0]["success"] == 0.0 and rows[-1]["success"] == 1.0 and rows[-1]["success_std"] == 0.0
    assert rows[-1]["expert_proportion"] == pytest.approx(5 / 7)
    # every (seed, episode) is traced on its own: forked workers give the same rows
    from ask4help.evaluation.executor import ForkedExecutor

    forked = oracle_points(problem(SETUP, Scripted(stop=2)), [0, 1, 2], "val", repeats=2, executor=ForkedExecutor(2))
    assert json.dumps(forked) == json.dumps(rows)  # NaN metrics (no distance to a target) compare as text


def test_a_task_without_state_is_refused_in_one_line():
    from ask4help.errors import Ask4HelpError
    from ask4help.tasks import get_task

    bare = Task(
        name="oracle-corridor-nostate",
        make_env=lambda split, seed: BareCorridor(),
        make_expert=WalkRight,
        splits=("train-ask", "val"),
    )
    get_task(bare)
    with pytest.raises(Ask4HelpError, match="get_state"):
        trace_episode(problem(HelpSetup(task=bare.name, loop=SETUP.loop), Scripted(stop=2)), 0, 0, "val")
    with pytest.raises(Ask4HelpError, match="get_state"):
        oracle_points(problem(HelpSetup(task=bare.name, loop=SETUP.loop), Scripted(stop=2)), [0, 1], "val")


def _play(asks_at: set[int]) -> dict:
    """One corridor episode of the agent that succeeds alone (walks right, Done at the goal), with
    the expert taking the steps in ``asks_at``."""
    from ask4help.help.train import make_help_env

    loop = make_help_env(problem(SETUP, Scripted(stop=G)), "val", 1, fixed_reward_config=0, episodes=[0])
    loop.reset(seed=0)
    t = 0
    while True:
        _, _, _, _, infos = loop.step(np.array([int(t in asks_at)]))
        t += 1
        if infos:
            return {k: float(v[0]) for k, v in infos["episode_metrics"].items() if not k.startswith("_")}


@pytest.mark.parametrize(
    "asks, interruptions, handback",
    [
        (set(), 0, 0),  # no help: nothing to hand back
        ({1, 2}, 1, 1),  # one request of two steps, then the agent finishes the job
        ({1, 3}, 2, 1),  # two separate requests
        ({1, G}, 2, 0),  # the expert takes the final Done: no hand-back
    ],
)
def test_burden_metrics_on_hand_computed_episodes(asks, interruptions, handback):
    m = _play(asks)
    assert m["success"] == 1.0 and m["episode_length"] == G + 1
    assert m["interruptions"] == m["help_requests"] == interruptions
    assert m["handback_success"] == handback
    assert m["expert_proportion"] == pytest.approx(len(asks) / (G + 1))


def test_over_ask_is_asking_where_the_agent_alone_would_have_succeeded():
    from ask4help.evaluation.evaluate import run_helper
    from ask4help.evaluation.helpers import ExpertOnly, NoHelp

    for stop, alone_succeeds in ((G, True), (2, False)):
        rows = run_helper(problem(SETUP, Scripted(stop=stop), agent_noise="episode"), ExpertOnly(), [0, 1], "val")
        assert [r["over_ask"] for r in rows] == [float(alone_succeeds)] * 2
        assert all(r["success"] == 1.0 for r in rows)
        quiet = run_helper(problem(SETUP, Scripted(stop=stop), agent_noise="episode"), NoHelp(), [0, 1], "val")
        assert [r["over_ask"] for r in quiet] == [0.0, 0.0]  # never asked
    batch = problem(SETUP, Scripted(stop=G), agent_noise="batch")
    assert "over_ask" not in run_helper(batch, ExpertOnly(), [0], "val")[0]


def test_per_episode_agent_noise_is_the_episodes_own_and_the_oracles():
    """With agent_noise="episode" an episode's agent randomness depends on its place in the list only:
    the same per-episode results for 1 or 4 envs, and the oracle's agent-alone run is the same one."""
    from ask4help.agents.base import freeze
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.evaluate import run_helper
    from ask4help.evaluation.helpers import NoHelp
    from ask4help.tasks import get_task
    from ask4help.tasks.objectnav import build_agent

    torch.manual_seed(3)
    agent = freeze(build_agent(get_task("objectnav-tiny").env("val")))  # untrained: it wanders at random
    setup = HelpSetup(task="objectnav-tiny")
    episodes = select_episodes(get_task("objectnav-tiny"), "val", limit=8)
    keys = ("success", "episode_length", "dist_to_target")
    one = run_helper(problem(setup, agent, agent_noise="episode"), NoHelp(), episodes, "val", num_envs=1, seed=5)
    four = run_helper(problem(setup, agent, agent_noise="episode"), NoHelp(), episodes, "val", num_envs=4, seed=5)
    assert [[r[k] for k in keys] for r in one] == [[r[k] for k in keys] for r in four]
    batch = run_helper(problem(setup, agent, agent_noise="batch"), NoHelp(), episodes, "val", num_envs=4, seed=5)
    assert [r["episode_length"] for r in batch] != [r["episode_length"] for r in four]  # the noise differs
    for i in (0, 5):
        traced = trace_episode(problem(setup, agent), episodes[i], i, "val", seed=5)
        assert [traced.alone[k] for k in keys] == [one[i][k] for k in keys]


@pytest.mark.parametrize("noisy_expert", [False, True])
def test_traces_as_lanes_equal_each_episodes_own_trace(noisy_expert):
    """The oracle's traces with their agent-alone runs as the lanes of one loop (chunks of 3 here,
    repeats' seeds mixed in a chunk) are each episode's own trace, takeovers included, with the
    task's expert and with one that draws (seeded per episode)."""
    from ask4help.agents.base import freeze
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.oracle import trace_lanes
    from ask4help.tasks import get_task
    from ask4help.tasks.objectnav import build_agent

    task = get_task("objectnav-tiny")
    torch.manual_seed(3)
    agent = freeze(build_agent(task.env("val")))  # untrained: most episodes fail and are taken over
    expert = task.corrupted_expert(0.3, seed=1) if noisy_expert else None
    prob = problem(HelpSetup(task="objectnav-tiny"), agent, expert=expert)
    episodes = select_episodes(task, "val", limit=4)
    jobs = [(s, e, i) for s in (5, 6) for i, e in enumerate(episodes)]
    laned = trace_lanes(prob, jobs, "val", lanes=3)
    one = [trace_episode(prob, e, i, "val", seed=s) for s, e, i in jobs]
    assert json.dumps([t.__dict__ for t in laned]) == json.dumps([t.__dict__ for t in one])
    assert sum(t.rescued is not None for t in one) >= 2 and len({t.takeover_step for t in one}) > 1
