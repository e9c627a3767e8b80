"""The :class:`Task` type: a small core (the user's contract) plus optional groups.

The core is what any user's task gives: a name, ``make_env``, ``make_expert``, the splits, its
episodes, how observations become tensors, and the metrics its env reports. The groups are
optional and say what a task *also* offers:

* :class:`AgentSpec` (``Task.agent``): a built-in agent that ``train-agent`` trains and checkpoints
  of it load into (its config class, DAgger defaults and teachers);
* :class:`EngineSpec` (``Task.engine``): a batched engine (all envs of a split as arrays), which
  training and evaluation then run on;
* :class:`ReportSpec` (``Task.report``): what its sweeps plot, its share of ``ask4help demo`` and
  the checkpoints shipped for it.

``ask4help.tasks.check_task`` runs one episode against the core contract.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ask4help.errors import Ask4HelpError, UnknownChoiceError

DRAWN_DEFAULT = 100  # episodes drawn by seed when a task without fixed lists is given no --episodes


def _seed_reset(episode: Any) -> dict:
    return {"seed": int(episode)}


def _options_reset(episode: Any) -> dict:
    return {"options": {"episode": episode}}


@dataclass(frozen=True)
class AgentSpec:
    """A task's built-in agent.

    Attributes:
        build: ``(env, cfg) -> FrozenAgent``: a fresh agent sized for ``env``'s spaces (``env`` may be
            a vector env), ``cfg`` an instance of :attr:`config`. Always called with both.
        config: the agent's config dataclass (its defaults build a new agent; a checkpoint records it).
        dagger: the task's ``ask4help.config.DAggerConfig`` defaults for ``train-agent --algo dagger``
            (None: ``DAggerConfig()``).
        teachers: ``{name: () -> Expert}``: DAgger teachers besides the task's expert (``train-agent
            --teacher NAME``; ``expert`` is always one).
    """

    build: Callable[[Any, Any], Any]
    config: type | None = None
    dagger: Any = None
    teachers: dict[str, Callable[[], Any]] = field(default_factory=dict)

    def config_class(self) -> type:
        if self.config is not None:
            return self.config
        from ask4help.config import AgentConfig

        return AgentConfig


@dataclass(frozen=True)
class EngineSpec:
    """A task's batched engine.

    Attributes:
        make: ``(split, num_envs, schedule) -> ask4help.rl.batched_engine.BatchedEngine``: all
            ``num_envs`` envs of the split as one engine, playing ``schedule`` (one episode list per env)
            or, with ``schedule=None``, drawing episodes as ``make_env``'s envs do. Its ``metric_keys``
            must be the task's.
        plays_seeds: whether the engine also takes reset seeds in its schedule (the episodes drawn from
            a split without fixed episodes), playing what ``make_env``'s env plays after
            ``reset(seed=s)``; evaluation and calibration on such a split then run on the engine too.
        deals: whether the engine also takes a :class:`~ask4help.rl.deals.Deal` as its
            schedule (its envs take tickets as they finish episodes) and names each env's ``ticket``
            and whether it is ``fresh`` (the built-in engines, on
            :class:`~ask4help.rl.batched_engine.ScheduledEngine`); an engine that plays only rows
            plays lanes' tickets round-robin, with the same numbers.
        warm: ``(split, executor) -> None`` or None: build, over ``executor``'s worker processes,
            what the split's engines look up and keep it in this process, so that workers forked
            after it inherit it instead of each building it again (3D ObjectNav's frames: the
            scenes rendered once). Called only with a forked executor
            (:func:`ask4help.evaluation.executor.warm_engine`).
    """

    make: Callable[[str, int, Sequence | None], Any]
    plays_seeds: bool = False
    deals: bool = False
    warm: Callable[[str, Any], None] | None = None


@dataclass(frozen=True)
class ReportSpec:
    """How a task is reported and what ships for it.

    Attributes:
        plot_metrics: the metrics (fractions, drawn in %) the sweep's report plots against help beside
            success, one ``<metric>_vs_help.png`` each.
        demo_episodes: how many val episodes ``ask4help demo`` sweeps for the task.
        shipped: names of checkpoints shipped for the task: ``{"agent": ..., "policy": ...}`` (a name
            whose file is missing means none).
        demo_engine: the evaluation engine ``ask4help demo`` sweeps on (``cached`` where the batched
            engine names its observations and the agent's encoder is the cost).
    """

    plot_metrics: tuple[str, ...] = ("spl",)
    demo_episodes: int = 90
    shipped: dict[str, str] = field(default_factory=dict)
    demo_engine: str = "auto"


@dataclass(frozen=True)
class Task:
    """Everything a task is. The core, with keyword arguments::

        Task(name="my-grid", make_env=lambda split, seed: MyEnv(split), make_expert=MyPlanner,
             splits=("train-agent", "train-ask", "val"))

    Attributes:
        name: recorded in every checkpoint made for the task.
        make_env: ``(split, seed) -> gymnasium.Env`` (seed: the env's construction seed, may be None).
        make_expert: ``() -> ask4help.experts.Expert``.
        splits: the split names; at least ``train-ask`` (Ask4Help training, calibration) and ``val``.
        fixed_episodes: ``split -> list`` of the split's fixed episodes, or None where a split has none.
        fixed_splits: the splits that have fixed episodes, where that is known without building
            their lists (a generated list can take seconds); None: ask ``fixed_episodes``.
        episode_reset: ``episode -> env.reset kwargs`` (default: ``options={"episode": e}`` for fixed
            episodes; a drawn episode is a seed, reset with ``seed=e``).
        obs_to_tensor: ``numpy obs batch -> dict of tensors`` for the agent (default: every key of a
            Dict observation as a tensor); needed where observations are not plain arrays.
        metric_keys: the task's own per-episode metrics beyond success, SPL, episode length and
            distance to target (read from the last step's ``info``).
        filter_episodes: ``(episodes, split, **filters) -> episodes`` for ``evaluate --scene/--category``.
        noise_actions: the actions the corrupted expert CE-eps draws from (default: every action).
        ask_rewards: ``() -> ask4help.config.AskRewardConfig``: the task's default Ask4Help reward
            recipe for ``ask4help train`` without ``--reward-configs`` (None: the graded recipe).
        config: the task's world config (a dataclass), recorded in its built-in agent's checkpoints.
        agent: the built-in agent (:class:`AgentSpec`), or None (give ``--agent module:attribute``).
        engine: the batched engine (:class:`EngineSpec`), or None (the generic loop over ``make_env``).
        report: :class:`ReportSpec`.
    """

    name: str
    make_env: Callable[[str, int | None], Any]
    make_expert: Callable[[], Any]
    splits: tuple[str, ...] = ("train-ask", "val")
    fixed_episodes: Callable[[str], Sequence | None] | None = None
    fixed_splits: tuple[str, ...] | None = None
    episode_reset: Callable[[Any], dict] = _options_reset
    obs_to_tensor: Callable | None = None
    metric_keys: tuple[str, ...] = ()
    filter_episodes: Callable[..., list] | None = None
    noise_actions: tuple[int, ...] | None = None
    ask_rewards: Callable[[], Any] | None = None
    config: Any = None
    agent: AgentSpec | None = None
    engine: EngineSpec | None = None
    report: ReportSpec = field(default_factory=ReportSpec)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise Ask4HelpError("a Task needs a non-empty name")
        for need in ("train-ask", "val"):
            if need not in self.splits:
                raise Ask4HelpError(
                    f"task {self.name!r} has splits {list(self.splits)}; it needs at least 'train-ask' and 'val'"
                )
        for attr, cls in (("agent", AgentSpec), ("engine", EngineSpec), ("report", ReportSpec)):
            value = getattr(self, attr)
            if value is not None and not isinstance(value, cls):
                raise Ask4HelpError(
                    f"task {self.name!r}: Task.{attr} must be an ask4help.tasks.{cls.__name__}, "
                    f"not a {type(value).__name__}"
                )

    # ------------------------------------------------------------------ splits and episodes
    def check_split(self, split: str) -> str:
        if split not in self.splits:
            raise UnknownChoiceError(f"{self.name} split", split, self.splits)
        return split

    def env(self, split: str, seed: int | None = None):
        return self.make_env(self.check_split(split), seed)

    def has_fixed_episodes(self, split: str) -> bool:
        if self.fixed_episodes is None:
            return False
        split = self.check_split(split)
        if self.fixed_splits is not None:
            return split in self.fixed_splits
        return self.fixed_episodes(split) is not None

    def episodes(self, split: str, n: int | None = None, seed: int = 0) -> list:
        """The split's fixed episodes (the first ``n``), or ``n`` episodes drawn by ``seed``: reset
        seeds, the same for the same (split, seed, n) whatever the number of envs."""
        self.check_split(split)
        fixed = self.fixed_episodes(split) if self.fixed_episodes is not None else None
        if fixed is not None:
            return list(fixed)[:n] if n is not None else list(fixed)
        if n is None:
            raise Ask4HelpError(
                f"task {self.name!r} has no fixed {split} episodes: give --episodes N (drawn from the split by seed)"
            )
        rng = np.random.default_rng([int(seed), zlib.crc32(split.encode()), 2022])
        return [int(s) for s in rng.integers(0, 2**31 - 1, size=int(n))]

    def episode_resetter(self, split: str) -> Callable[[Any], dict]:
        """How ``env.reset`` starts an episode of ``split``: ``episode -> reset kwargs`` (a fixed
        episode, or a drawn seed)."""
        return self.episode_reset if self.has_fixed_episodes(split) else _seed_reset

    # ------------------------------------------------------------------ experts
    def corrupted_expert(self, eps: float, seed: int = 0):
        """CE-eps: the task's expert, replaced with probability eps by a uniformly random action of
        :attr:`noise_actions` (default: every action of the env)."""
        from ask4help.experts.corrupted import CorruptedExpert

        actions = self.noise_actions
        if actions is None:
            env = self.env("val")
            actions = tuple(range(int(env.action_space.n)))
            env.close()
        return CorruptedExpert(self.make_expert(), eps, non_end_actions=actions, seed=seed)

    def default_ask_rewards(self):
        """The task's default Ask4Help reward configuration (:attr:`ask_rewards`, else the graded
        recipe, ``AskRewardConfig()``)."""
        from ask4help.config import AskRewardConfig

        if self.ask_rewards is None:
            return AskRewardConfig()
        cfg = self.ask_rewards()
        if not isinstance(cfg, AskRewardConfig):
            raise Ask4HelpError(
                f"task {self.name!r}: ask_rewards() returned a {type(cfg).__name__}, "
                "not an ask4help.config.AskRewardConfig"
            )
        return cfg

    # ------------------------------------------------------------------ the built-in agent
    def agent_config_class(self) -> type:
        """The config class of the task's built-in agent (``AgentConfig`` for a task without one)."""
        if self.agent is None:
            from ask4help.config import AgentConfig

            return AgentConfig
        return self.agent.config_class()

    def new_agent(self, env, cfg: Any = None):
        """A fresh built-in agent of the task for ``env`` (``cfg``: an instance of its config class,
        default: the class's defaults)."""
        if self.agent is None:
            raise Ask4HelpError(
                f"task {self.name!r} has no built-in agent: give --agent module:attribute "
                "(a FrozenAgent, or a function returning one)"
            )
        return self.agent.build(env, self.agent_config_class()() if cfg is None else cfg)

    def check_teacher(self, name: str) -> str:
        """``name`` if it is one of the task's DAgger teachers (``expert`` and the agent's teachers),
        else the one-line error naming them."""
        teachers = self.agent.teachers if self.agent is not None else {}
        if name != "expert" and name not in teachers:
            raise UnknownChoiceError(f"DAgger teacher of task {self.name!r}", name, ("expert", *teachers))
        return name

    def make_teacher(self, name: str = "expert"):
        """A fresh DAgger teacher: ``expert`` (the task's expert) or one of the agent's teachers."""
        return self.make_expert() if self.check_teacher(name) == "expert" else self.agent.teachers[name]()

    # ------------------------------------------------------------------ engines
    @property
    def engines(self) -> tuple[str, ...]:
        """The help-loop engines this task can run on: ``batched`` (with :attr:`engine`) and
        ``reference`` (always)."""
        return ("batched", "reference") if self.engine is not None else ("reference",)

    def check_engine(self, engine: str) -> str:
        """``engine`` when this task can run on it; a one-line error for ``batched`` on a task without one."""
        if engine not in self.engines:
            raise Ask4HelpError(
                f"--engine {engine}: task {self.name!r} has no batched engine (Task.engine); use --engine reference"
            )
        return engine

    @property
    def default_engine(self) -> str:
        """``batched`` where the task offers a batched engine, else ``reference``."""
        return self.engines[0]

    def batched_engine(self, split: str, num_envs: int, schedule: Sequence | None = None):
        """The task's batched engine over ``num_envs`` envs of ``split`` (see :class:`EngineSpec`)."""
        if self.engine is None:
            raise Ask4HelpError(
                f"task {self.name!r} has no batched engine: use the reference engine (--engine reference)"
            )
        return self.engine.make(self.check_split(split), num_envs, schedule)

    def engine_plays(self, split: str) -> bool:
        """Whether the batched engine can play ``split``'s episodes (fixed ones, or drawn seeds where
        it plays seeds)."""
        return self.engine is not None and (self.has_fixed_episodes(split) or self.engine.plays_seeds)

    # ------------------------------------------------------------------ shipped checkpoints
    def shipped_path(self, kind: str):
        """The path of the checkpoint shipped for the task (``kind``: ``agent`` or ``policy``), or None
        when it ships none (no name, or no file of that name)."""
        from ask4help.shipped import shipped_checkpoint

        name = self.report.shipped.get(kind)
        if not name:
            return None
        path = shipped_checkpoint(name)
        return path if path.exists() else None


__all__ = ["DRAWN_DEFAULT", "AgentSpec", "EngineSpec", "ReportSpec", "Task"]
