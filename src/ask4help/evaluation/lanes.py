"""Lanes: many operating points as the envs of one batched help loop.

An evaluation of ``P`` operating points (an Ask4Help policy's reward configurations and ask
thresholds, Naive Helper's ``p``, Model Confusion's ``eps``, M x N, the agent or the expert alone)
over the same episodes runs, one point at a time, ``P`` loops of ``E`` envs, each step one small
forward of the agent (and of the policy). As lanes it runs loops of ``k * E`` envs over the
``k * N`` *tickets* of ``k`` points (ticket ``t``: point ``t // N``'s episode ``t % N``, with that
point's helper, reward configuration, step limit and evaluation seed): an env that finishes an
episode takes the next ticket (:class:`~ask4help.rl.deals.Deal`), so one forward of the
agent, and one of each policy, serves ``k`` points at once, and no env idles while tickets remain
(a loop that dealt each point's episodes to fixed envs idled a third of its env steps).

**Same numbers.** Under common random numbers (:mod:`ask4help.help.noise`) a lane's episode has the
same draws as in the one-point run: an episode's draws are functions of its key and the step, not
of the batch. What batch composition can change is float rounding of the forwards (a matrix
product of 1024 rows is not summed like one of 16), so a decision sitting on a threshold can flip;
``tests/test_lanes.py`` checks lanes against one-point runs, and the shipped calibrations are
measured through lanes.

**Repeats as lanes.** A point may carry its own evaluation ``seed`` (:class:`AskPoint`,
:class:`HelperPoint`): its lanes key their episodes' draws with it (``LoopOptions.noise_seeds``), so
the repeats of one point (``evaluate --repeats``: :func:`run_repeats`) are lanes of one loop too.

**Memory.** A loop holds per lane the agent's and the policy's recurrent states and one boolean
per step of the episode (who acted): a few kB per lane, a few MB at the default
:data:`LANES_PER_LOOP`. A sweep's job holds its repeats in one loop (5 x 1,024 envs in the
committed ObjectNav val sweep) and keeps every ticket's rows: that sweep's largest process peaked
at 573 MB resident (docs/benchmarks.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from ask4help.evaluation.evaluate import agent_alone, mark_over_ask, row_keys
from ask4help.evaluation.helpers import Helper, HelperInputs
from ask4help.help.noise import STREAM_ASK, bernoulli, episode_identity
from ask4help.help.problem import HelpProblem
from ask4help.help.runner import run_tickets
from ask4help.help.train import Lanes, make_lane_env
from ask4help.rl.deals import Deal

LANES_PER_LOOP = 1024  # envs of one lanes loop (docs/benchmarks.md: lanes)


@dataclass(frozen=True)
class AskPoint:
    """An operating point of an Ask4Help policy: reward configuration ``reward_config``, decisions
    sampled (``ask_threshold`` None) or asking exactly when ``P(expert) > ask_threshold``; ``seed``:
    the evaluation seed of its episodes' draws (a repeat; None: the loop's, ``LanePlan.seed``)."""

    reward_config: int
    ask_threshold: float | None = None
    seed: int | None = None


@dataclass(frozen=True)
class HelperPoint:
    """Any other helper as an operating point: ``make_helper()`` builds it (Naive Helper, Model
    Confusion, M x N, ...), at reward configuration ``reward_config`` (what the loop observes);
    ``seed`` as :class:`AskPoint`'s (the helper is reset with it too)."""

    make_helper: Callable[[], Helper]
    reward_config: int = 0
    seed: int | None = None


class Ask4HelpLanes(Helper):
    """The Ask4Help helper with an operating point per env: ``thresholds[b]`` (NaN: sampled from the
    episode's own stream, as :class:`~ask4help.evaluation.helpers.Ask4HelpHelper` does under common
    random numbers). :meth:`decide_lanes` decides for some of the envs only (the others keep their
    recurrent states)."""

    name = "ask4help"

    def __init__(self, policy, thresholds: np.ndarray):
        self.policy = policy.eval()
        self.thresholds = np.asarray(thresholds, dtype=np.float64)

    def reset(self, num_envs, seed):
        self.state = self.policy.initial_state(num_envs)

    def decide(self, inputs, obs, episode_start):
        return self.decide_lanes(inputs, obs, episode_start, np.arange(inputs.num_envs), self.thresholds)

    def decide_lanes(self, inputs, obs, episode_start, lanes: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
        """The decisions of envs ``lanes`` (``inputs``, ``obs`` and ``episode_start`` are theirs) at
        their ``thresholds``."""
        every = len(lanes) == self.state.shape[1]
        state = self.state if every else self.state[:, lanes]
        tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
        _, p_expert, state = self.policy.decide(tensors, state, torch.as_tensor(episode_start), True)
        if every:
            self.state = state
        else:
            self.state[:, lanes] = state
        p = p_expert.numpy()
        sampled = np.isnan(thresholds)
        ask = (p > np.where(sampled, np.inf, thresholds)).astype(np.int64)
        if sampled.any():
            drawn = bernoulli(p, inputs.noise_keys, inputs.steps, STREAM_ASK)
            ask = np.where(sampled, drawn, ask)
        return ask


@dataclass(frozen=True)
class LanePlan:
    """How lanes run: ``envs`` per point (each point's own run would have that many), the loop's
    ``seed``, the ``engine`` (``batched``, ``reference`` or ``cached``) and about how many envs one
    loop holds."""

    envs: int = 16
    seed: int = 0
    engine: str = "batched"
    lanes_per_loop: int = LANES_PER_LOOP


PointRun = tuple[list[dict[str, float]], list[list[bool]]]  # per-episode metrics, and who acted at each step


def run_lanes(
    problem: HelpProblem,
    policy,
    points: Sequence[AskPoint | HelperPoint],
    episodes: Sequence,
    split: str,
    plan: LanePlan = LanePlan(),
) -> list[PointRun]:
    """Per point (an operating point of ``policy``, or another helper), its per-episode metrics and
    who-records in the order of ``episodes``: what
    :func:`~ask4help.evaluation.evaluate.run_helper_who` gives for each point with
    ``num_envs=plan.envs`` (but ``over_ask``), as lanes of loops of about ``plan.lanes_per_loop`` envs."""
    envs = max(1, min(plan.envs, len(episodes)))
    per_loop = max(1, plan.lanes_per_loop // envs)
    out: list[PointRun] = []
    for start in range(0, len(points), per_loop):
        chunk = points[start : start + per_loop]
        out.extend(_run_chunk(problem, policy, chunk, episodes, split, replace(plan, envs=envs)))
    return out


def run_repeats(
    problem: HelpProblem,
    policy,
    point: AskPoint | HelperPoint,
    episodes: Sequence,
    split: str,
    seeds: Sequence[int],
    plan: LanePlan = LanePlan(),
) -> list[PointRun]:
    """``point`` once per evaluation seed of ``seeds`` (``evaluate --repeats``): per seed, what
    :func:`run_points_repeats` gives for it."""
    return [runs[0] for runs in run_points_repeats(problem, policy, [point], episodes, split, seeds, plan)]


def run_points_repeats(
    problem: HelpProblem,
    policy,
    points: Sequence[AskPoint | HelperPoint],
    episodes: Sequence,
    split: str,
    seeds: Sequence[int],
    plan: LanePlan = LanePlan(),
) -> list[list[PointRun]]:
    """Every point of ``points`` once per evaluation seed of ``seeds`` (a repeat is another seed of
    the episodes' draws), all of them lanes of loops of about ``plan.lanes_per_loop`` envs: per seed,
    per point, the per-episode metrics (with ``over_ask``) and who-records
    :func:`~ask4help.evaluation.evaluate.run_helper_who` gives with that seed. ``problem`` runs under
    episode noise with the task's own expert (a repeat of a corrupted expert is another expert)."""
    laned = [replace(point, seed=int(s)) for s in seeds for point in points]
    every = run_lanes(problem, policy, laned, episodes, split, plan)
    out = []
    for r, s in enumerate(seeds):
        alone = agent_alone(problem, episodes, split, plan.envs, int(s), plan.engine)
        runs = every[r * len(points) : (r + 1) * len(points)]
        for rows, _ in runs:
            mark_over_ask(rows, alone)
        out.append(runs)
    return out


class _Dealt:
    """The helpers of a loop's lanes, each env deciding as the operating point of the ticket it plays
    now (ticket ``t`` is point ``t // E``'s episode ``t % E``): one :class:`Ask4HelpLanes` over every
    env playing an Ask4Help point (one policy forward), one helper per other point over the envs
    playing its tickets."""

    def __init__(self, policy, points, episodes: int):
        self.point_of = np.repeat(np.arange(len(points)), episodes)  # per ticket
        self.is_ask = np.array([isinstance(p, AskPoint) for p in points])
        threshold = [p.ask_threshold if isinstance(p, AskPoint) else None for p in points]
        self.threshold = np.array([np.nan if t is None else t for t in threshold], dtype=np.float64)
        self.asks = Ask4HelpLanes(policy, self.threshold) if self.is_ask.any() else None
        self.others = [(j, p.make_helper(), p.seed) for j, p in enumerate(points) if isinstance(p, HelperPoint)]

    @property
    def step_limits(self) -> list[int | None] | None:
        """Per point, the loop's own step limit its helper sets (None where no helper sets one)."""
        limits = [None] * len(self.is_ask)
        for j, helper, _ in self.others:
            limits[j] = helper.step_limit
        return None if all(x is None for x in limits) else limits

    def reset(self, num_envs, seed):
        if self.asks is not None:
            self.asks.reset(num_envs, seed)
        for _, helper, own in self.others:
            helper.reset(num_envs, seed if own is None else own)

    def decide_tickets(self, inputs, obs, episode_start, tickets: np.ndarray) -> np.ndarray:
        """Every env's decision as the point of its ticket (``tickets``: the loop's, per env)."""
        point = self.point_of[tickets]
        ask = np.zeros(inputs.num_envs, dtype=np.int64)
        groups = [] if self.asks is None else [(None, np.flatnonzero(self.is_ask[point]))]
        groups += [(k, np.flatnonzero(point == j)) for k, (j, _, _) in enumerate(self.others)]
        for k, lanes in groups:
            if not len(lanes):
                continue
            keys = None if inputs.noise_keys is None else inputs.noise_keys[lanes]
            sub = HelperInputs(agent_logits=inputs.agent_logits[lanes], steps=inputs.steps[lanes], noise_keys=keys)
            sub_obs, start = {name: v[lanes] for name, v in obs.items()}, episode_start[lanes]
            if k is None:
                ask[lanes] = self.asks.decide_lanes(sub, sub_obs, start, lanes, self.threshold[point[lanes]])
            else:
                ask[lanes] = self.others[k][1].decide(sub, sub_obs, start)
        return ask


def _run_chunk(problem, policy, points, episodes, split, plan: LanePlan) -> list[PointRun]:
    """One loop of ``plan.envs`` lanes per point of ``points``, every lane taking the next of the
    points' episodes (tickets) when it finishes one, so no lane idles while tickets remain."""
    engine, e = plan.engine, len(episodes)
    identities = [episode_identity(ep, k) for k, ep in enumerate(episodes)]
    tickets = len(points) * e
    deal = Deal.shared(episodes, np.tile(np.arange(e), len(points)), min(plan.envs * len(points), tickets))
    configs = [p.reward_config for p in points]
    seeds = None
    if any(p.seed is not None for p in points):  # repeats as lanes: each its own episodes' draws
        seeds = np.repeat([plan.seed if p.seed is None else p.seed for p in points], e).tolist()
    helper = _Dealt(policy, points, e)
    limits = helper.step_limits
    loop = make_lane_env(
        problem,
        split,
        Lanes(
            deal,
            identities * len(points),
            configs[0] if len(set(configs)) == 1 else np.repeat(configs, e).tolist(),
            None if limits is None else [limits[j] for j in range(len(points)) for _ in range(e)],
            seeds,
        ),
        engine="batched" if engine == "cached" else engine,
        feature_cache=engine == "cached",
    )
    helper.reset(loop.num_envs, plan.seed)
    keys = row_keys(problem, loop)
    try:
        metrics, who = run_tickets(
            loop,
            tickets,
            lambda obs, st: helper.decide_tickets(HelperInputs.of(loop), obs, st, loop.tickets),
            plan.seed,
        )
    finally:
        loop.close()
    return [
        ([{k: m[k] for k in keys} for m in metrics[j * e : (j + 1) * e]], who[j * e : (j + 1) * e])
        for j in range(len(points))
    ]


__all__ = [
    "LANES_PER_LOOP",
    "Ask4HelpLanes",
    "AskPoint",
    "HelperPoint",
    "LanePlan",
    "PointRun",
    "run_lanes",
    "run_points_repeats",
    "run_repeats",
]
