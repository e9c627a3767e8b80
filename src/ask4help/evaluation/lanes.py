"""Lanes: many operating points of one Ask4Help policy as the envs of one batched help loop.

An evaluation of ``P`` operating points (reward configurations, ask thresholds) over the same
episodes runs, one point at a time, ``P`` loops of ``E`` envs, each step one small forward of the
agent and of the policy. As lanes it runs loops of ``k * E`` envs: lane ``(p, l)`` is env ``l`` of
point ``p``'s own run (it plays ``episodes[l::E]`` in order, with point ``p``'s reward configuration
and ask threshold), so one forward of the agent and one of the policy serve ``k`` points at once.

**Same numbers.** Under common random numbers (:mod:`ask4help.help.noise`) a lane's episode has the
same draws as in the one-point run: an episode's draws are functions of its key and the step, not
of the batch. What batch composition can change is float rounding of the forwards (a matrix
product of 1024 rows is not summed like one of 16), so a decision sitting on a threshold can flip;
``tests/test_lanes.py`` checks lanes against one-point runs, and the shipped calibrations are
measured through lanes.

**Memory.** A loop holds per lane the agent's and the policy's recurrent states and one boolean
per step of the episode (who acted): a few kB per lane, a few MB at the default
:data:`LANES_PER_LOOP`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from ask4help.evaluation.helpers import Helper, HelperInputs
from ask4help.help.noise import STREAM_ASK, bernoulli, episode_identity
from ask4help.help.problem import HelpProblem
from ask4help.help.runner import interleave, run_episodes
from ask4help.help.terms import BURDEN_METRICS, HELP_METRICS
from ask4help.help.train import Lanes, make_lane_env

LANES_PER_LOOP = 1024  # envs of one lanes loop (docs/benchmarks.md: lanes)


@dataclass(frozen=True)
class AskPoint:
    """An operating point of an Ask4Help policy: reward configuration ``reward_config``, decisions
    sampled (``ask_threshold`` None) or asking exactly when ``P(expert) > ask_threshold``."""

    reward_config: int
    ask_threshold: float | None = None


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


def run_ask_lanes(
    problem: HelpProblem,
    policy,
    points: Sequence[AskPoint],
    episodes: Sequence,
    split: str,
    plan: LanePlan = LanePlan(),
) -> list[PointRun]:
    """Per point, its per-episode metrics and who-records in the order of ``episodes``: what
    :func:`~ask4help.evaluation.evaluate.run_helper_who` gives for each point with
    ``num_envs=plan.envs`` (but ``over_ask``), as lanes of loops of about ``plan.lanes_per_loop`` envs."""
    envs = max(1, min(plan.envs, len(episodes)))
    per_loop = max(1, plan.lanes_per_loop // envs)
    out: list[PointRun] = []
    for start in range(0, len(points), per_loop):
        chunk = points[start : start + per_loop]
        out.extend(_run_chunk(problem, policy, chunk, episodes, split, replace(plan, envs=envs)))
    return out


def _run_chunk(problem, policy, points, episodes, split, plan: LanePlan) -> list[PointRun]:
    """One loop: ``plan.envs`` lanes per point of ``points``."""
    envs, engine = plan.envs, plan.engine
    identities = [episode_identity(e, k) for k, e in enumerate(episodes)]
    schedule = [list(episodes[lane::envs]) for _ in points for lane in range(envs)]
    ids = [identities[lane::envs] for _ in points for lane in range(envs)]
    configs = [p.reward_config for p in points for _ in range(envs)]
    thresholds = [np.nan if p.ask_threshold is None else p.ask_threshold for p in points for _ in range(envs)]
    loop = make_lane_env(
        problem,
        split,
        Lanes(schedule, ids, configs),
        engine="batched" if engine == "cached" else engine,
        feature_cache=engine == "cached",
    )
    helper = Ask4HelpLanes(policy, np.array(thresholds))
    helper.reset(loop.num_envs, plan.seed)
    keys = (*HELP_METRICS, *BURDEN_METRICS, *loop.metric_keys)
    if problem.setup.rewards.task_reward_weight != 0.0:
        keys = (*keys, "task_return")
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


__all__ = ["LANES_PER_LOOP", "Ask4HelpLanes", "AskPoint", "LanePlan", "PointRun", "run_ask_lanes"]
