"""The oracle frontier: the least help a takeover helper could need, found in hindsight.

For each episode the oracle first watches the agent alone, with the episode's own draws (common
random numbers, :mod:`ask4help.help.noise`: the same draws every other method plays it with), and
keeps the env's state before every step. If the agent succeeds the episode costs nothing. If it
fails (a wrong End, or the step limit), the oracle looks back at every state ``s_t`` the agent
reached (after ``t`` agent steps) and runs the task's expert from a copy of it to the end: the
expert takes over at the step where that is cheapest, by expert proportion ``d / (t + d)``
(``objective="proportion"``, the default) or by expert steps ``d`` (``objective="steps"``). An
episode the expert cannot finish from any of those states stays a failure.

The curve: rescuing the ``k`` cheapest failing episodes gives success ``(S0 + k) / N`` at expert
proportion ``(sum of their costs) / N`` (the mean over episodes of each one's proportion, as every
other helper is measured), the least for that success. Points are taken at fractions ``q`` of
the rescuable failures (``param``) and averaged over seeds like every other point.

What the oracle knows: the agent's own trajectory with its randomness (so whether it will fail,
and every state it passes through), and the expert's exact result from each of those states.
What it does not know, and so never does: what the agent would do after the expert handed control
back (the agent's beliefs after expert steps are another trajectory), so it takes over at most
once per episode and keeps the expert to the end.

Why it is a bound: a helper that hands over to the expert once (at step ``t``) and never back, on
the same agent randomness, sees exactly the agent's first ``t`` steps alone, and then needs the
expert's steps from ``s_t``; the oracle takes the cheapest ``t`` for each episode and the
cheapest episodes for each success level, so no such helper reaches a success level with less
help. For helpers that hand back (Ask4Help may) it is not a strict bound: a single expert step
that puts the agent back on track can cost less than a takeover. How often that happens is what
``handback_success`` measures. Ask4Help and the baselines play each episode with the same agent
draws, so the comparison is draw for draw, and the oracle with no rescues is the agent alone.

The task's env must offer ``get_state()`` / ``set_state()`` (through wrappers), as ObjectNav does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ask4help.envs.hooks import all_envs, env_context
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.metrics import aggregate, aggregate_repeats
from ask4help.help.noise import episode_identity
from ask4help.help.problem import HelpProblem
from ask4help.help.terms import BURDEN_METRICS, HELP_METRICS
from ask4help.help.train import Lanes, make_lane_env
from ask4help.rl.deals import Deal
from ask4help.tasks import Task, episode_metrics

OBJECTIVES = ("proportion", "steps")
FRACTIONS = tuple(np.round(np.linspace(0.0, 1.0, 21), 3))  # of the rescuable failures


@dataclass(frozen=True)
class OracleEpisode:
    """One episode in hindsight: the agent alone, and the cheapest takeover when it fails."""

    alone: dict  # the episode's metrics with the agent alone (every HELP_METRICS key)
    rescued: dict | None  # the metrics with the expert taking over at ``takeover_step`` (None: none works)
    takeover_step: int | None = None

    @property
    def cost(self) -> float:
        """The rescue's expert proportion (inf when it cannot be rescued, 0 when it needs none)."""
        if self.alone["success"] == 1.0:
            return 0.0
        return math.inf if self.rescued is None else self.rescued["expert_proportion"]


class OracleUnavailable(Ask4HelpError):
    """The task's env cannot give the oracle what it needs (``get_state`` / ``set_state``)."""


def _state_io(env):
    try:
        get, set_ = env.get_wrapper_attr("get_state"), env.get_wrapper_attr("set_state")
        if callable(get) and callable(set_):
            return get, set_
    except AttributeError:
        pass
    raise OracleUnavailable(
        "the oracle needs get_state() / set_state() on the task's env (to run the expert from "
        "the states the agent reached); this task's env has none"
    )


def require_state_io(task: Task, split: str) -> None:
    """Raise :class:`OracleUnavailable` (one line) unless the task's env offers ``get_state`` /
    ``set_state``: the oracle's check, for commands that want it before their other work."""
    probe = task.env(split)
    try:
        _state_io(probe)
    finally:
        probe.close()


def _objective(objective: str, t: int, d: int) -> float:
    """A takeover's cost: its expert proportion ``d / (t + d)``, or its expert steps ``d``."""
    return d / (t + d) if objective == "proportion" else float(d)


def _expert_from(
    env, expert, state: dict, t: int, keys: Sequence[str], objective: str = "proportion", worse_than: float = math.inf
) -> dict | None:
    """The metrics of the episode when the expert takes over from ``state`` (after ``t`` agent steps)
    and acts to the end; None when it fails, or when its cost (which only grows with every expert
    step) already exceeds ``worse_than`` (it could not be the cheapest)."""
    _, set_state = _state_io(env)
    set_state(state)
    d = 0
    while True:
        _, _, term, trunc, info = env.step(int(expert.act(env)))
        d += 1
        if not (term or trunc) and _objective(objective, t, d) > worse_than:
            return None
        if term or trunc:
            m = episode_metrics(info, t + d, keys)
            if m["success"] != 1.0:
                return None
            m.update(
                {
                    "expert_proportion": d / (t + d),
                    "expert_actions": float(d),
                    "asked_at_all": 1.0,
                    "longest_expert_span": float(d),
                    "help_requests": 1.0,
                    "interruptions": 1.0,
                    "handback_success": 0.0,
                }
            )
            return m


def trace_episode(
    problem: HelpProblem, episode, index: int, split: str, seed: int = 0, objective: str = "proportion"
) -> OracleEpisode:
    """The agent alone on one episode (``index``: its place in the list; its draws are the
    episode's own under ``seed``), then the cheapest takeover by the problem's expert (None: the
    task's own): :func:`trace_lanes` of that one episode."""
    return trace_lanes(problem, [(seed, episode, index)], split, objective)[0]


def _cheapest_takeover(env, expert, states, alone: dict, keys, metric_keys, objective: str) -> OracleEpisode:
    """The failing episode's cheapest takeover, the earliest among equals. Latest states first:
    their takeovers are usually the cheapest, and a rollout stops as soon as its cost exceeds the
    best so far (exact: a cost only grows with every expert step)."""
    best, best_t, best_key = None, None, math.inf
    with env_context(env, "observations_off"):  # the takeovers read the state only
        for t in range(len(states) - 1, -1, -1):
            m = _expert_from(env, expert, states[t], t, metric_keys, objective, best_key)
            if m is None:
                continue
            key = _objective(objective, t, int(m["expert_actions"]))
            if key <= best_key:
                best, best_t, best_key = m, t, key
    if best is not None:
        best = {k: best.get(k, alone.get(k, float("nan"))) for k in keys}
    return OracleEpisode(alone, best, best_t)


TRACE_LANES = 64  # episodes whose agent-alone runs share one loop (bounds the states kept per loop)


def trace_lanes(
    problem: HelpProblem,
    jobs: Sequence[tuple[int, object, int]],
    split: str,
    objective: str = "proportion",
    lanes: int = TRACE_LANES,
) -> list[OracleEpisode]:
    """:func:`trace_episode` of each ``(seed, episode, index)`` of ``jobs``, in order, with the
    agent-alone runs of up to ``lanes`` of them as the envs of one loop: one agent forward serves them
    all (each env plays its one episode under its own seed's draws: ``Lanes.noise_seeds``), and the
    expert's takeovers then run from each failing episode's kept states, one episode after another.
    An episode's draws are its own, so each trace is the one-episode trace (float rounding of the
    batched forward aside: ``tests/test_oracle.py`` checks they agree)."""
    if objective not in OBJECTIVES:
        raise Ask4HelpError(f"unknown oracle objective {objective!r}; expected one of: {', '.join(OBJECTIVES)}")
    base = replace(problem, success_predictor=None, agent_noise="episode")
    out: list[OracleEpisode] = []
    for start in range(0, len(jobs), lanes):
        chunk = jobs[start : start + lanes]
        spec = Lanes(
            Deal.strided([e for _, e, _ in chunk], len(chunk)),  # env k plays ticket k, its one episode
            [episode_identity(e, i) for _, e, i in chunk],
            0,
            noise_seeds=[s for s, _, _ in chunk],
        )
        loop = make_lane_env(replace(base, expert=problem.expert or problem.task.make_expert()), split, spec)
        try:
            with all_envs(loop.envs, "lookup_observations"):  # envs that can look them up do (the same values)
                out.extend(_trace_chunk(loop, chunk[0][0], objective))
        finally:
            loop.close()
    return out


def _trace_chunk(loop, seed: int, objective: str) -> list[OracleEpisode]:
    """The traces of the loop's envs, one episode each: the agent alone on all at once, keeping each
    env's state before its every step, then each failing episode's cheapest takeover."""
    keys = (*HELP_METRICS, *BURDEN_METRICS, *loop.metric_keys)
    n = loop.num_envs
    get = [_state_io(env)[0] for env in loop.envs]
    states: list[list[dict]] = [[] for _ in range(n)]
    alone: list[dict | None] = [None] * n
    loop.reset(seed=seed)
    while any(a is None for a in alone):
        running = [i for i in range(n) if alone[i] is None]
        for i in running:
            states[i].append(get[i]())
        _, _, _, _, infos = loop.step(np.zeros(n, dtype=np.int64))
        if not infos:
            continue
        block = infos["episode_metrics"]
        for i in running:
            if block["_success"][i]:  # env i's episode ended at this step
                alone[i] = {k: float(block[k][i]) for k in keys if "_" + k in block and block["_" + k][i]}
    traced = []
    for i in range(n):
        if alone[i]["success"] == 1.0:
            traced.append(OracleEpisode(alone[i], None))
            continue
        expert = loop.engine.expert_of(i)  # seeded by the episode's key, as trace_episode's one env's
        traced.append(_cheapest_takeover(loop.envs[i], expert, states[i], alone[i], keys, loop.metric_keys, objective))
    return traced


def frontier(traced: Sequence[OracleEpisode], fractions: Sequence[float] = FRACTIONS) -> list[dict]:
    """Per fraction ``q`` of the rescuable failures (cheapest first): the mean metrics over episodes."""
    order = sorted(
        (i for i, e in enumerate(traced) if math.isfinite(e.cost) and e.cost > 0), key=lambda i: (traced[i].cost, i)
    )
    rows = []
    for q in fractions:
        rescued = set(order[: int(round(q * len(order)))])
        rows.append(aggregate([e.rescued if i in rescued else e.alone for i, e in enumerate(traced)]))
    return rows


def trace_chunk_size(traces: int, workers: int) -> int:
    """Traces per chunk of :func:`oracle_points`: up to :data:`TRACE_LANES`, at least one chunk per worker."""
    return max(1, min(TRACE_LANES, -(-traces // workers)))


def oracle_points(
    problem: HelpProblem,
    episodes: Sequence,
    split: str,
    *,
    repeats: int = 1,
    seed: int = 0,
    objective: str = "proportion",
    executor=None,
    progress=None,
) -> list[dict]:
    """The oracle's curve as results rows (method ``"oracle"``, param ``q``), mean and std over ``repeats`` seeds.

    Every (seed, episode) is traced on its own draws, in chunks of up to :data:`TRACE_LANES` traces
    whose agent-alone runs are the lanes of one loop (:func:`trace_lanes`), so an ``executor``
    (:mod:`ask4help.evaluation.executor`) spreads the chunks over its workers (at least one chunk
    per worker) with the same result as one process; ``progress(k)`` is called as the k-th trace
    comes back."""
    require_state_io(problem.task, split)  # refuse an env without get_state / set_state before any work
    jobs = [(seed + r, episodes[i], i) for r in range(repeats) for i in range(len(episodes))]
    size = trace_chunk_size(len(jobs), max(1, int(getattr(executor, "workers", 1))))
    chunks = [jobs[k : k + size] for k in range(0, len(jobs), size)]

    def trace(chunk) -> list[OracleEpisode]:
        return trace_lanes(problem, chunk, split, objective)

    traced: list[OracleEpisode] = []
    for got in (executor.map if executor is not None else map)(trace, chunks):
        for t in got:
            traced.append(t)
            if progress is not None:
                progress(len(traced) - 1)
    n = len(episodes)
    per_seed = [frontier(traced[r * n : (r + 1) * n]) for r in range(repeats)]
    return [
        {"method": "oracle", "param": float(q), **aggregate_repeats([rows[j] for rows in per_seed])}
        for j, q in enumerate(FRACTIONS)
    ]


__all__ = [
    "FRACTIONS",
    "OBJECTIVES",
    "TRACE_LANES",
    "OracleEpisode",
    "OracleUnavailable",
    "frontier",
    "oracle_points",
    "require_state_io",
    "trace_chunk_size",
    "trace_episode",
    "trace_lanes",
]
