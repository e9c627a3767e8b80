"""Lanes: many operating points as the envs of one batched help loop.

An evaluation of ``P`` operating points (an Ask4Help policy's reward configurations and ask
thresholds, Naive Helper's ``p``, Model Confusion's ``eps``, M x N, the agent or the expert alone)
over the same episodes runs, one point at a time, ``P`` loops of ``E`` envs, each step one small
forward of the agent (and of the policy). As lanes it runs loops of ``k * E`` envs: lane ``(p, l)``
is env ``l`` of point ``p``'s own run (it plays ``episodes[l::E]`` in order, with point ``p``'s
helper, reward configuration and step limit), so one forward of the agent, and one of each policy,
serve ``k`` points at once.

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
:data:`LANES_PER_LOOP`.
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
from ask4help.help.runner import interleave, run_episodes
from ask4help.help.train import Lanes, make_lane_env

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
    random numbers)."""

    name = "ask4help"

    def __init__(self, policy, thresholds: np.ndarray):
        self.policy = policy.eval()
        self.thresholds = np.asarray(thresholds, dtype=np.float64)
        self.sampled = np.isnan(self.thresholds)

    def reset(self, num_envs, seed):
        self.state = self.policy.initial_state(num_envs)

    def decide(self, inputs, obs, episode_start):
        tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
        _, p_expert, self.state = self.policy.decide(tensors, self.state, torch.as_tensor(episode_start), True)
        p = p_expert.numpy()
        ask = (p > np.where(self.sampled, np.inf, self.thresholds)).astype(np.int64)
        if self.sampled.any():
            drawn = bernoulli(p, inputs.noise_keys, inputs.steps, STREAM_ASK)
            ask = np.where(self.sampled, drawn, ask)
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
    """``point`` once per evaluation seed of ``seeds`` (``evaluate --repeats``: a repeat is another
    seed of the episodes' draws), as lanes of loops of about ``plan.lanes_per_loop`` envs: per seed,
    the per-episode metrics (with ``over_ask``) and who-records
    :func:`~ask4help.evaluation.evaluate.run_helper_who` gives with that seed. ``problem`` runs under
    episode noise with the task's own expert (a repeat of a corrupted expert is another expert)."""
    runs = run_lanes(problem, policy, [replace(point, seed=int(s)) for s in seeds], episodes, split, plan)
    for (rows, _), s in zip(runs, seeds, strict=True):
        mark_over_ask(rows, agent_alone(problem, episodes, split, plan.envs, int(s), plan.engine))
    return runs


class _Groups(Helper):
    """The helpers of a loop's lanes, each deciding for its own envs: one :class:`Ask4HelpLanes` over
    every Ask4Help lane (one policy forward), one helper per other point."""

    def __init__(self, groups: list[tuple[Helper, np.ndarray, int | None]]):
        self.groups = groups

    def reset(self, num_envs, seed):
        for helper, idx, own in self.groups:
            helper.reset(len(idx), seed if own is None else own)

    def decide(self, inputs, obs, episode_start):
        ask = np.zeros(inputs.num_envs, dtype=np.int64)
        for helper, idx, _ in self.groups:
            keys = None if inputs.noise_keys is None else inputs.noise_keys[idx]
            sub = HelperInputs(agent_logits=inputs.agent_logits[idx], steps=inputs.steps[idx], noise_keys=keys)
            ask[idx] = helper.decide(sub, {k: v[idx] for k, v in obs.items()}, episode_start[idx])
        return ask


def _helpers(policy, points, envs: int) -> tuple[_Groups, list[int | None]]:
    """The lanes' helpers and each lane's step limit (``envs`` lanes per point, in order)."""
    lane = np.arange(len(points) * envs).reshape(len(points), envs)
    asks = [j for j, p in enumerate(points) if isinstance(p, AskPoint)]
    groups, limits = [], [None] * lane.size
    if asks:
        thresholds = [points[j].ask_threshold for j in asks for _ in range(envs)]
        thresholds = np.array([np.nan if t is None else t for t in thresholds])
        groups.append((Ask4HelpLanes(policy, thresholds), lane[asks].reshape(-1), None))
    for j, p in enumerate(points):
        if isinstance(p, HelperPoint):
            helper = p.make_helper()
            groups.append((helper, lane[j], p.seed))
            for b in lane[j]:
                limits[b] = helper.step_limit
    return _Groups(groups), limits


def _run_chunk(problem, policy, points, episodes, split, plan: LanePlan) -> list[PointRun]:
    """One loop: ``plan.envs`` lanes per point of ``points``."""
    envs, engine = plan.envs, plan.engine
    identities = [episode_identity(e, k) for k, e in enumerate(episodes)]
    schedule = [list(episodes[lane::envs]) for _ in points for lane in range(envs)]
    ids = [identities[lane::envs] for _ in points for lane in range(envs)]
    configs = [p.reward_config for p in points for _ in range(envs)]
    seeds = None
    if any(p.seed is not None for p in points):  # repeats as lanes: each its own episodes' draws
        seeds = [plan.seed if p.seed is None else p.seed for p in points for _ in range(envs)]
    helper, limits = _helpers(policy, points, envs)
    loop = make_lane_env(
        problem,
        split,
        Lanes(schedule, ids, configs, None if all(s is None for s in limits) else limits, seeds),
        engine="batched" if engine == "cached" else engine,
        feature_cache=engine == "cached",
    )
    helper.reset(loop.num_envs, plan.seed)
    keys = row_keys(problem, loop)
    who: list[list[list[bool]]] = [[] for _ in schedule]
    try:
        per_env = run_episodes(
            loop,
            [len(s) for s in schedule],
            lambda obs, st: helper.decide(HelperInputs.of(loop), obs, st),
            plan.seed,
            who=who,
        )
    finally:
        loop.close()
    runs = []
    for j in range(len(points)):
        lanes = slice(j * envs, (j + 1) * envs)
        runs.append(([{k: m[k] for k in keys} for m in interleave(per_env[lanes])], interleave(who[lanes])))
    return runs


__all__ = [
    "LANES_PER_LOOP",
    "Ask4HelpLanes",
    "AskPoint",
    "HelperPoint",
    "LanePlan",
    "PointRun",
    "run_lanes",
    "run_repeats",
]
