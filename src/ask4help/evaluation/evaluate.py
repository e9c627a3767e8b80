"""Evaluate a helper (who acts each step) with a frozen agent and an expert over fixed episodes.

Episodes are spread over ``num_envs`` envs of one help loop (env i runs episodes i::num_envs);
every step is one batched agent forward. Each env contributes exactly its share of episodes, so
the result is the mean over exactly the requested episodes, whatever the batch size.

The loop runs on the task's batched engine where it has one and the expert is the task's own
(``engine="auto"``), else on the reference engine over the task's envs. Both give the same episodes,
the same agent draws (batch or episode noise) and so the same metrics, bit for bit
(``tests/test_batched_evaluation.py``); the batched engine is only faster. It runs without the
agent's feature cache, whose features round differently in the 5th digit, so that an evaluation
never depends on the engine; ``engine="cached"`` asks for it (the batched engine with the frozen
agent's encoder features looked up per observation, :mod:`ask4help.agents.feature_cache`), meant
for a task whose encoder costs most of a step (objectnav3d's CNN; the speed-up is not measured);
its numbers differ from the other engines' only where that rounding flips a sampled action or a
tie (rare: statistically the same, not bit for bit). A corrupted expert (CE-eps) and the oracle need the
reference envs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial

from ask4help.config import ENGINES
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.helpers import Helper, HelperInputs
from ask4help.evaluation.metrics import aggregate
from ask4help.experts.base import Expert
from ask4help.help.corrupted_engine import corrupts_engine_expert
from ask4help.help.problem import HelpProblem
from ask4help.help.runner import run_tickets
from ask4help.help.terms import BURDEN_METRICS, HELP_METRICS
from ask4help.help.train import make_help_env
from ask4help.tasks import Task

EVAL_ENGINES = ("auto", *ENGINES, "cached")


def evaluation_engine(task: Task, engine: str = "auto", expert: Expert | None = None, split: str | None = None) -> str:
    """The help loop an evaluation runs on: ``batched`` or ``reference``. ``auto``: batched where the
    task has a batched engine, ``expert`` is None (the task's own expert) or CE-eps over it
    (:mod:`ask4help.help.corrupted_engine`) and the episodes of
    ``split`` are the task's fixed ones, or reset seeds that the task's engine plays
    (``EngineSpec.plays_seeds``; other tasks' drawn episodes are reset seeds of per-env envs)."""
    if engine not in EVAL_ENGINES:
        raise UnknownChoiceError("--engine", engine, EVAL_ENGINES)
    has_engine = task.engine is not None
    # the engine plays the split's episodes: its fixed ones, or reset seeds where the engine takes them
    fixed = split is None or task.has_fixed_episodes(split) or (has_engine and task.engine.plays_seeds)
    own = expert is None or corrupts_engine_expert(task, expert)  # the engine's expert, or CE-eps over it
    if engine == "auto":
        return "batched" if has_engine and own and fixed else "reference"
    if engine in ("batched", "cached"):
        task.check_engine("batched")
        if not own:
            raise Ask4HelpError(
                f"--engine {engine} answers with the task's own expert or CE-eps over it; another expert "
                "needs --engine reference"
            )
        if not fixed:
            raise Ask4HelpError(
                f"--engine {engine} plays the task's fixed episodes; task {task.name!r} has none for "
                f"{split!r} (its episodes are drawn reset seeds): use --engine reference"
            )
    return engine


def evaluation_loop(
    problem: HelpProblem,
    helper: Helper,
    episodes: Sequence,
    split: str,
    num_envs: int,
    engine: str,
    shared: bool = False,
):
    """``(loop, engine)``: the help loop ``helper`` is evaluated (or deployed) on, and the resolved
    engine (:func:`evaluation_engine`). The loop runs ``problem`` with the helper's step limit, shows
    the policy the helper's reward configuration, and plays ``episodes`` on ``num_envs`` envs (env
    ``i`` episodes ``i::num_envs``, or, ``shared``, the next episode when it finishes one);
    ``cached`` is the batched engine with the agent's encoder features looked up."""
    engine = evaluation_engine(problem.task, engine, problem.expert, split)
    loop = make_help_env(
        problem.with_step_limit(helper.step_limit),
        split,
        num_envs,
        episodes=episodes,
        fixed_reward_config=helper.reward_config,
        engine="batched" if engine == "cached" else engine,
        feature_cache=engine == "cached",
        shared=shared,
    )
    if engine == "cached" and getattr(loop, "feature_cache", None) is None:
        loop.close()
        raise Ask4HelpError(
            f"--engine cached: task {problem.task.name!r}'s batched engine names no observations, or the "
            "agent has no separate encoder (FrozenAgent.encode / step_features): use --engine batched"
        )
    return loop, engine


def run_helper(*args, **kwargs) -> list[dict[str, float]]:
    """Per-episode metrics of a helper: :func:`run_helper_who`'s rows (the same arguments)."""
    return run_helper_who(*args, **kwargs)[0]


def run_helper_who(
    problem: HelpProblem,
    helper: Helper,
    episodes: Sequence,
    split: str,
    num_envs: int = 16,
    seed: int = 0,
    engine: str = "auto",
    on_episode: Callable[[int, dict[str, float]], bool] | None = None,
) -> tuple[list[dict[str, float]], list[list[bool]]]:
    """Per-episode metrics (in the order of ``episodes``: fixed episodes of the task, or drawn
    seeds, see :func:`ask4help.evaluation.episodes.select_episodes`) of ``helper`` on ``problem``,
    and each episode's per-step record of who acted (True = the expert), in the same order.

    With the problem's ``agent_noise="episode"`` each episode's agent randomness is its own (seeded
    by the episode's place in the list), the same for every helper, so the agent alone is run on the
    same episodes too and ``over_ask`` says whether the helper asked in an episode the agent alone
    (same randomness) would have succeeded. ``engine``: see :func:`evaluation_engine` (the result
    is the same on either, but for ``cached``: module docstring).

    ``on_episode(position, row)`` sees each episode's row in list order (an episode is held back until
    those before it in the list have finished) and may stop the run by returning True: the results
    are then the episodes up to and including that one, the same rows as a run without it gives
    them (the drift alarm, :mod:`ask4help.evaluation.drift`)."""
    expert = problem.expert
    num_envs = max(1, min(num_envs, len(episodes)))
    # under episode noise an episode plays the same on any env at any time: an env that finishes
    # takes the next episode (no env idles while episodes remain); under batch noise env i plays
    # episodes i::num_envs, as the draws of the batch depend on it
    shared = problem.agent_noise == "episode"
    loop, engine = evaluation_loop(problem, helper, episodes, split, num_envs, engine, shared)
    if expert is not None:
        expert.seed(seed)
    helper.reset(num_envs, seed)
    keys = row_keys(problem, loop)
    in_order = None if on_episode is None else _InListOrder(keys, on_episode)
    try:
        metrics, who = run_tickets(
            loop,
            len(episodes),
            lambda obs, start: helper.decide(HelperInputs.of(loop), obs, start),
            seed,
            on_episode=in_order,
        )
    finally:
        loop.close()
    n = len(episodes) if in_order is None or in_order.stopped_at is None else in_order.stopped_at
    rows, who_rows, episodes = [{k: m[k] for k in keys} for m in metrics[:n]], who[:n], episodes[:n]
    if problem.agent_noise == "episode":
        from ask4help.evaluation.helpers import NoHelp

        alone = rows if isinstance(helper, NoHelp) else agent_alone(problem, episodes, split, num_envs, seed, engine)
        mark_over_ask(rows, alone)
    return rows, who_rows


class _InListOrder:
    """An ``on_episode`` of :func:`ask4help.help.runner.run_tickets` that hands the callback each
    episode's row in list order (ticket ``t`` is the list's episode ``t``); ``stopped_at``: how many
    positions it had seen when it asked to stop."""

    def __init__(self, keys, callback):
        self.keys, self.callback = keys, callback
        self.waiting: dict[int, dict[str, float]] = {}
        self.next = 0
        self.stopped_at: int | None = None

    def __call__(self, ticket: int, metrics: dict[str, float]) -> bool:
        self.waiting[ticket] = {k: metrics[k] for k in self.keys}
        while self.next in self.waiting:
            position, self.next = self.next, self.next + 1
            if self.callback(position, self.waiting.pop(position)):
                self.stopped_at = self.next
                return True
        return False


def row_keys(problem: HelpProblem, loop) -> tuple[str, ...]:
    """The metrics of an evaluation's per-episode rows: the help and burden metrics, the task's own,
    and (with a task reward in the rewards) the episode's summed task reward, its exact return."""
    keys = (*HELP_METRICS, *BURDEN_METRICS, *loop.metric_keys)
    return (*keys, "task_return") if problem.setup.rewards.task_reward_weight != 0.0 else keys


def mark_over_ask(rows: list[dict[str, float]], alone: list[dict[str, float]]) -> None:
    """Add ``over_ask`` to each row: the helper asked in an episode the agent alone (same draws) won."""
    for r, a in zip(rows, alone, strict=True):
        r["over_ask"] = float(r["asked_at_all"] == 1.0 and a["success"] == 1.0)


_ALONE: dict = {}  # agent_alone's rows, most recent last
_ALONE_SIZE = 64


def agent_alone(
    problem: HelpProblem, episodes: Sequence, split: str, num_envs: int = 16, seed: int = 0, engine: str = "auto"
) -> list[dict[str, float]]:
    """The agent alone's per-episode rows under episode noise (what ``over_ask`` compares with),
    computed once per (task, setup, agent, split, episodes, seed) in a process and reused: under episode
    noise they do not depend on the helper, the reward configuration, the expert (never asked), the
    success predictor or the batch size, so a sweep's points share them instead of each running the
    agent alone again (it was half a sweep's cost)."""
    from ask4help.evaluation.helpers import NoHelp

    key = _alone_key(problem, episodes, split, seed, engine)
    if key is not None and key in _ALONE:
        return _ALONE[key]
    alone = replace(problem, expert=None, success_predictor=None, agent_noise="episode")
    rows = run_helper(
        alone,
        NoHelp(),
        episodes,
        split,
        num_envs=num_envs,
        seed=seed,
        engine=engine if engine in ("reference", "cached") else "auto",
    )
    if key is not None:
        _keep_alone(key, rows)
    return rows


def _alone_key(problem: HelpProblem, episodes: Sequence, split: str, seed: int, engine: str) -> tuple | None:
    """What :func:`agent_alone`'s rows depend on (None: episodes of a user's task that are not hashable)."""
    try:
        key = (problem.task.name, problem.setup, problem.agent, split, tuple(episodes), seed, engine == "cached")
        hash(key)
    except TypeError:
        return None
    return key


def _keep_alone(key: tuple, rows: list[dict]) -> None:
    _ALONE[key] = rows
    while len(_ALONE) > _ALONE_SIZE:
        _ALONE.pop(next(iter(_ALONE)))


def warm_agent_alone(
    problem: HelpProblem, episodes: Sequence, split: str, num_envs: int, seeds: Sequence[int], engine: str, executor
) -> None:
    """:func:`agent_alone` at each of ``seeds`` not kept yet, one seed per worker of ``executor`` (a
    forked one; nothing otherwise), kept here: the workers a sweep forks after it reuse the rows
    instead of each running the agent alone again (every worker of every stage needed them)."""
    from ask4help.evaluation.executor import ForkedExecutor

    if not isinstance(executor, ForkedExecutor):
        return
    keys = {s: _alone_key(problem, episodes, split, s, engine) for s in dict.fromkeys(seeds)}
    todo = [s for s, key in keys.items() if key is not None and key not in _ALONE]
    run = partial(_agent_alone_at, problem, episodes, split, num_envs, engine)
    for s, rows in zip(todo, executor.map(run, todo)):
        _keep_alone(keys[s], rows)


def _agent_alone_at(problem, episodes, split, num_envs, engine, seed):
    return agent_alone(problem, episodes, split, num_envs, seed, engine)


def evaluate_helper(*args, **kwargs) -> dict[str, float]:
    """:func:`run_helper` aggregated: means over episodes plus ``episodes``."""
    return aggregate(run_helper(*args, **kwargs))


def aggregate_with_burden(rows: list[dict[str, float]], who: list[list[bool]], seed: int = 0) -> dict[str, float]:
    """Means over episodes plus the person's idle (and the agents' wait) share at each fleet size
    (:mod:`ask4help.evaluation.burden`), simulated on these episodes."""
    from ask4help.evaluation.burden import idle_shares

    return {**aggregate(rows), **idle_shares(who, seed=seed)}
