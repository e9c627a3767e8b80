"""``ask4help.Task``: one object that says everything a task is, and the registry of tasks.

Every command takes a task by registered name (``objectnav``, ``objectnav-tiny``) or as
``module:attribute`` naming an :class:`Task` (or a function without arguments that returns one)
in a module importable from the current directory or ``PYTHONPATH``. Nothing above the task layer
(``help/``, ``evaluation/``, ``rl/``) knows which task it runs.

What a task's env must give (everything else has a default):

==========================  =========================================================================
``info`` key (last step)    meaning, and the default when the env does not give it
==========================  =========================================================================
``success`` (required)      bool: the episode succeeded. (Or ``info["episode_metrics"]["success"]``.)
``spl``                     success weighted by path length; default: from ``shortest_path_length``
                            when the env gives it (``S * L* / max(L, L*)``), else NaN (shown n/a)
``shortest_path_length``    L*, optimal number of actions from the start (End included)
``dist_to_target``          remaining distance to the goal at the end; default NaN
``episode_metrics``         a dict with any of the above (ObjectNav gives all of them here)
==========================  =========================================================================

``episode_length`` is counted by the help loop. A task's own extra metrics (``Task.metric_keys``)
are read from the same places. ``get_state()`` / ``set_state()`` on the env (through wrappers) are
optional: without them training still writes its checkpoints and model, and ``--resume`` says
that the continuation is not exact.

Episodes: a task with fixed evaluation episodes returns them from ``fixed_episodes(split)`` and
starts one with ``env.reset(**episode_reset(episode))`` (default: ``options={"episode": e}``).
Without fixed lists, an episode is a reset seed drawn from the split by the evaluation seed, so
the same seed gives the same episodes whatever the number of envs.
"""

from __future__ import annotations

import importlib
import math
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
class Task:
    """Everything a task is. Build it with keyword arguments::

        Task(name="my-grid", make_env=lambda split, seed: MyEnv(split), make_expert=MyPlanner,
             splits=("train-agent", "train-ask", "val"))

    Attributes:
        name: recorded in every checkpoint made for the task.
        make_env: ``(split, seed) -> gymnasium.Env`` (seed: the env's construction seed, may be None).
        make_expert: ``() -> ask4help.experts.Expert``.
        splits: the split names; at least ``train-ask`` (Ask4Help training, calibration) and ``val``.
        fixed_episodes: ``split -> list`` of the split's fixed episodes, or None where a split has none.
        episode_reset: ``episode -> env.reset kwargs`` (default: ``options={"episode": e}`` for fixed
            episodes; a drawn episode is a seed, reset with ``seed=e``).
        obs_to_tensor: ``numpy obs batch -> dict of tensors`` for the agent (default: every key of a
            Dict observation as a tensor); needed where observations are not plain arrays.
        metric_keys: the task's own per-episode metrics beyond success, SPL, episode length and
            distance to target (read from the last step's ``info``).
        plot_metrics: the metrics (fractions, drawn in %) the sweep's report plots against help beside
            success, one ``<metric>_vs_help.png`` each (default SPL; rearrangement: Fixed Strict).
        demo_episodes: how many val episodes ``ask4help demo`` sweeps for the task (its share of a
            demo that stays within 5 minutes on 2 cores).
        filter_episodes: ``(episodes, split, **filters) -> episodes`` for ``evaluate --scene/--category``.
        build_agent: ``env -> FrozenAgent``: the task's built-in agent (for ``train-agent`` and to load
            its checkpoints); None when the task has none (give ``--agent module:attribute``).
        agent_config: the config dataclass of the built-in agent (stored in its checkpoints).
        shipped: names of checkpoints shipped for the task: ``{"agent": ..., "policy": ...}``.
        config: the task's own config (a dataclass), recorded in the built-in agent's checkpoints.
        noise_actions: the actions the corrupted expert CE-eps draws from (default: every action;
            ObjectNav: every action but End).
        ask_rewards: ``() -> ask4help.config.AskRewardConfig``: the task's default Ask4Help reward
            recipe, used by ``ask4help train --task`` when no ``--reward-configs`` is given (its dense
            task term, ``task_reward_weight``, included); None: the graded recipe without a task term.
            The policy's checkpoint records the configuration it was trained with.
        make_batched_engine: ``(split, num_envs, schedule) -> ask4help.envs.batched_engine.BatchedEngine``:
            all ``num_envs`` envs of the split as one batched engine, playing ``schedule`` (one
            episode list per env) or, with ``schedule=None``, drawing episodes as ``make_env``'s envs
            do. Optional: with it, ``ask4help train`` runs the batched help loop (``--engine
            batched``, :mod:`ask4help.help.batched_loop`); without it, the reference loop over
            ``make_env``'s envs. The engine's ``metric_keys`` must be the task's ``metric_keys``
            (its ``BatchStep.metrics`` carry them).
        engine_plays_seeds: whether :attr:`make_batched_engine` also takes reset seeds in its schedule
            (the episodes drawn from a split without fixed episodes, :meth:`episodes`), playing the
            episode ``make_env``'s env plays after ``reset(seed=s)``; then evaluation and calibration
            on such a split run on the engine too (objectnav3d's train splits).
        dagger: the task's ``ask4help.config.DAggerConfig`` defaults for ``train-agent --algo dagger``
            (None: ``DAggerConfig()``).
        teachers: ``{name: () -> Expert}``: DAgger teachers besides the task's expert (``train-agent
            --teacher NAME``; ``expert`` is always one), e.g. objectnav3d's ``search``, which only
            uses what the student could have seen.
    """

    name: str
    make_env: Callable[[str, int | None], Any]
    make_expert: Callable[[], Any]
    splits: tuple[str, ...] = ("train-ask", "val")
    fixed_episodes: Callable[[str], Sequence | None] | None = None
    episode_reset: Callable[[Any], dict] = _options_reset
    obs_to_tensor: Callable | None = None
    metric_keys: tuple[str, ...] = ()
    plot_metrics: tuple[str, ...] = ("spl",)
    demo_episodes: int = 90
    filter_episodes: Callable[..., list] | None = None
    build_agent: Callable[[Any], Any] | None = None
    agent_config: type | None = None
    shipped: dict[str, str] = field(default_factory=dict)
    config: Any = None
    noise_actions: tuple[int, ...] | None = None
    ask_rewards: Callable[[], Any] | None = None
    make_batched_engine: Callable[[str, int, Sequence | None], Any] | None = None
    engine_plays_seeds: bool = False
    dagger: Any = None
    teachers: dict[str, Callable[[], Any]] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise Ask4HelpError("a Task needs a non-empty name")
        for need in ("train-ask", "val"):
            if need not in self.splits:
                raise Ask4HelpError(f"task {self.name!r} has splits {list(self.splits)}; it needs at least "
                                    "'train-ask' and 'val'")

    def default_ask_rewards(self):
        """The task's default Ask4Help reward configuration (:attr:`ask_rewards`, else the graded
        recipe, ``AskRewardConfig()``)."""
        from ask4help.config import AskRewardConfig

        if self.ask_rewards is None:
            return AskRewardConfig()
        cfg = self.ask_rewards()
        if not isinstance(cfg, AskRewardConfig):
            raise Ask4HelpError(f"task {self.name!r}: ask_rewards() returned a {type(cfg).__name__}, "
                                "not an ask4help.config.AskRewardConfig")
        return cfg

    def check_teacher(self, name: str) -> str:
        """``name`` if it is one of the task's DAgger teachers (``expert`` and :attr:`teachers`), else
        the one-line error naming them."""
        if name != "expert" and name not in self.teachers:
            raise UnknownChoiceError(f"DAgger teacher of task {self.name!r}", name, ("expert", *self.teachers))
        return name

    def make_teacher(self, name: str = "expert"):
        """A fresh DAgger teacher: ``expert`` (the task's expert) or one of :attr:`teachers`."""
        return self.make_expert() if self.check_teacher(name) == "expert" else self.teachers[name]()

    @property
    def engines(self) -> tuple[str, ...]:
        """The help-loop engines this task can train on: ``batched`` (when it offers
        :attr:`make_batched_engine`) and ``reference`` (always)."""
        return ("batched", "reference") if self.make_batched_engine is not None else ("reference",)

    def check_engine(self, engine: str) -> str:
        """``engine`` when this task can run on it; a one-line error for ``batched`` on a task without one."""
        if engine not in self.engines:
            raise Ask4HelpError(f"--engine {engine}: task {self.name!r} has no batched engine "
                                "(Task.make_batched_engine); use --engine reference")
        return engine

    @property
    def default_engine(self) -> str:
        """``batched`` where the task offers a batched engine, else ``reference``."""
        return self.engines[0]

    def batched_engine(self, split: str, num_envs: int, schedule: Sequence | None = None):
        """The task's batched engine over ``num_envs`` envs of ``split`` (see :attr:`make_batched_engine`)."""
        if self.make_batched_engine is None:
            raise Ask4HelpError(f"task {self.name!r} has no batched engine: use the reference engine "
                                "(--engine reference)")
        return self.make_batched_engine(self.check_split(split), num_envs, schedule)

    def check_split(self, split: str) -> str:
        if split not in self.splits:
            raise UnknownChoiceError(f"{self.name} split", split, self.splits)
        return split

    def env(self, split: str, seed: int | None = None):
        return self.make_env(self.check_split(split), seed)

    def has_fixed_episodes(self, split: str) -> bool:
        return self.fixed_episodes is not None and self.fixed_episodes(self.check_split(split)) is not None

    def episodes(self, split: str, n: int | None = None, seed: int = 0) -> list:
        """The split's fixed episodes (the first ``n``), or ``n`` episodes drawn by ``seed``: reset
        seeds, the same for the same (split, seed, n) whatever the number of envs."""
        self.check_split(split)
        fixed = self.fixed_episodes(split) if self.fixed_episodes is not None else None
        if fixed is not None:
            return list(fixed)[:n] if n is not None else list(fixed)
        if n is None:
            raise Ask4HelpError(f"task {self.name!r} has no fixed {split} episodes: give --episodes N "
                                "(drawn from the split by seed)")
        rng = np.random.default_rng([int(seed), zlib.crc32(split.encode()), 2022])
        return [int(s) for s in rng.integers(0, 2**31 - 1, size=int(n))]

    def new_agent(self, env, cfg: Any = None):
        """A fresh built-in agent of the task for ``env`` (``cfg``: its ``agent_config``)."""
        if self.build_agent is None:
            raise Ask4HelpError(f"task {self.name!r} has no built-in agent: give --agent module:attribute "
                                "(a FrozenAgent, or a function returning one)")
        return self.build_agent(env) if cfg is None else self.build_agent(env, cfg)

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

    def episode_resetter(self, split: str) -> Callable[[Any], dict]:
        """How ``env.reset`` starts an episode of ``split``: ``episode -> reset kwargs`` (a fixed
        episode, or a drawn seed)."""
        return self.episode_reset if self.has_fixed_episodes(split) else _seed_reset


# --------------------------------------------------------------------------- the env contract
def spl(success: bool, shortest_path_length: int, path_length: int) -> float:
    """Success weighted by path length: S * L* / max(L, L*), with lengths counted in actions."""
    if not success:
        return 0.0
    if shortest_path_length <= 0:
        raise ValueError("shortest_path_length must be positive (End counts as an action)")
    return float(shortest_path_length / max(path_length, shortest_path_length))


def episode_metrics(info: dict, length: int, extra_keys: Sequence[str] = (), failed: bool = False) -> dict[str, float]:
    """The per-episode task metrics from the last step's ``info`` (see ``ask4help.tasks`` for the
    contract): ``success`` is required; SPL, distance to target and the task's own metrics are
    read where given (SPL also from ``shortest_path_length``), NaN otherwise."""
    given = {**info, **(info.get("episode_metrics") or {})}
    if "success" not in given and not failed:
        raise Ask4HelpError("the task env ended an episode without info['success'] (see ask4help.tasks: "
                            "the last step's info must say whether the episode succeeded)")
    success = 0.0 if failed else float(given["success"])
    if failed:
        value = 0.0
    elif "spl" in given:
        value = float(given["spl"])
    elif "shortest_path_length" in given:
        value = spl(bool(success), int(given["shortest_path_length"]), length)
    else:
        value = math.nan
    out = {"success": success, "spl": value, "episode_length": float(given.get("episode_length", length)),
           "dist_to_target": float(given.get("dist_to_target", math.nan))}
    for k in extra_keys:
        out[k] = float(given.get(k, math.nan))
    return out


# --------------------------------------------------------------------------- registry
_BUILTIN = {
    "objectnav": "ask4help.envs.objectnav.task:OBJECTNAV",
    "objectnav-tiny": "ask4help.envs.objectnav.task:OBJECTNAV_TINY",
    "rearrangement": "ask4help.envs.rearrangement.task:REARRANGEMENT",
    "rearrangement-tiny": "ask4help.envs.rearrangement.task:REARRANGEMENT_TINY",
    "objectnav3d": "ask4help.envs.objectnav3d.task:OBJECTNAV3D",
    "objectnav3d-tiny": "ask4help.envs.objectnav3d.task:OBJECTNAV3D_TINY",
}
_REGISTRY: dict[str, Task] = {}
_BY_REF: dict[str, Task] = {}


def register_task(task: Task) -> Task:
    """Make ``task`` available by its name in this process (a name may be registered once)."""
    if not isinstance(task, Task):
        raise Ask4HelpError(f"register_task needs an ask4help.Task, got {type(task).__name__}")
    known = _REGISTRY.get(task.name)
    if known is not None and known is not task:
        raise Ask4HelpError(f"another task is already registered as {task.name!r}")
    _REGISTRY[task.name] = task
    return task


def task_names() -> list[str]:
    return sorted(set(_BUILTIN) | set(_REGISTRY))


def builtin_task_names() -> list[str]:
    """The tasks shipped with the package, in the order they were added."""
    return list(_BUILTIN)


def import_ref(ref: str, what: str) -> Any:
    """The object ``module:attribute`` names (called when it is a function without arguments
    and not already what the caller wants is left to the caller)."""
    module_name, _, attr = ref.partition(":")
    if not module_name or not attr:
        raise Ask4HelpError(f"{what} {ref!r}: expected module:attribute")
    import sys

    if "" not in sys.path:  # the current directory, as `python -m` would have it
        sys.path.insert(0, "")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise Ask4HelpError(f"{what} {ref!r}: cannot import module {module_name!r} ({e})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise Ask4HelpError(f"{what} {ref!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def get_task(ref: str | Task) -> Task:
    """A task by registered name, as ``module:attribute``, or the Task itself."""
    if isinstance(ref, Task):
        return register_task(ref)
    if not isinstance(ref, str):
        raise Ask4HelpError(f"a task is a name or module:attribute, got {type(ref).__name__}")
    if ref in _REGISTRY:
        return _REGISTRY[ref]
    if ref in _BUILTIN:
        return register_task(_load(_BUILTIN[ref], "task"))
    if ":" in ref:
        if ref not in _BY_REF:  # imported once per process
            _BY_REF[ref] = register_task(_load(ref, "--task"))
        return _BY_REF[ref]
    raise UnknownChoiceError("task", ref, [*task_names(), "module:attribute"])


def _load(ref: str, what: str) -> Task:
    obj = import_ref(ref, what)
    if not isinstance(obj, Task) and callable(obj):
        obj = obj()
    if not isinstance(obj, Task):
        raise Ask4HelpError(f"{what} {ref!r} is a {type(obj).__name__}, not an ask4help.Task "
                            "(or a function returning one)")
    return obj


__all__ = ["DRAWN_DEFAULT", "Task", "episode_metrics", "get_task", "import_ref", "register_task", "spl", "task_names"]
