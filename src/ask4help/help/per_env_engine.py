"""The generic batched engine: a task's per-env gymnasium envs, stepped one by one, as a :class:`BatchedEngine`.

:class:`PerEnvEngine` lets the one help loop (:class:`~ask4help.help.loop.HelpVectorEnv`) run any
task (see ``ask4help.tasks`` for the env contract), and any :class:`~ask4help.experts.base.Expert`
(a corrupted expert, a person, or none): the expert's action in env i is ``expert.act(envs[i])``,
asked only where the expert acts. It is the ``reference`` engine: the per-env envs stay the
reference that the tasks' own batched engines are tested equal against.

* with ``episodes``, env i plays ``episodes[i]`` in order through ``env.reset(**reset_kwargs(e))``,
  cycling (or the envs take the tickets of a :class:`~ask4help.rl.deals.Deal`); without,
  each env picks its own episodes (seeded ``seed + i`` by :meth:`reset`);
* autoreset is SAME_STEP: an env that ends an episode (terminated or truncated) resets at once and
  the step's observation is the next episode's first;
* the episode metrics are read from the last step's ``info`` through
  :func:`~ask4help.tasks.episode_metrics` (``info["success"]``, SPL, distance to target and the
  task's ``metric_keys``); for an episode still running they are the env's ``episode_metrics()``
  merged over its ``info`` (what the loop reports when its step limit cuts the episode);
* ``get_state`` / ``set_state`` are the envs' own, found through wrappers (:attr:`can_save_state`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ask4help.errors import Ask4HelpError
from ask4help.experts.base import Expert
from ask4help.rl.batched_engine import BatchStep
from ask4help.rl.deals import Dealer, DealsTickets, as_deal
from ask4help.tasks import episode_metrics


class PerEnvEngine(DealsTickets):
    """``envs`` (one gymnasium env each) as a batched engine whose expert is ``expert``."""

    def __init__(
        self,
        envs: Sequence[gym.Env],
        expert: Expert,
        episodes: Sequence[Sequence[Any]] | None = None,
        reset_kwargs: Callable[[Any], dict] | None = None,
        metric_keys: Sequence[str] = (),
    ):
        self.envs = list(envs)
        if not self.envs:
            raise ValueError("a per-env engine needs at least one env")
        space = self.envs[0].action_space
        if not isinstance(space, spaces.Discrete):
            raise Ask4HelpError(f"the help loop needs a Discrete action space, the task env has {space}")
        self.num_envs = len(self.envs)
        self.num_actions = int(space.n)
        self.expert = expert
        self._experts: list[Expert] | None = None  # per-env copies of an expert with its own randomness
        # env i plays episodes[i] in order (cycling), or the envs take a Deal's tickets; None: the env
        # picks its own episodes
        self.deal = None if episodes is None else as_deal(episodes)
        if self.deal is not None and self.deal.num_envs != self.num_envs:
            raise ValueError("episodes needs one non-empty episode list per env")
        self.dealer = None if self.deal is None else Dealer(self.deal)
        self._reset_kwargs = reset_kwargs or (lambda e: {"options": {"episode": e}})
        self.metric_keys = tuple(metric_keys)
        self.cursor = [0] * self.num_envs  # episodes each env has started
        self.steps = np.zeros(self.num_envs, dtype=np.int64)  # steps of each env's current episode
        self._obs: list = [None] * self.num_envs
        self._metrics_fns = [_env_method(e, "episode_metrics") for e in self.envs]

    @property
    def max_steps(self) -> int:
        """The episode step limit of the envs (MiniGrid's ``max_steps`` or the registered
        ``max_episode_steps``); 0 when the env names none."""
        env = self.envs[0]
        return int(getattr(env.unwrapped, "max_steps", None) or (env.spec.max_episode_steps if env.spec else 0) or 0)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        self.cursor = [0] * self.num_envs
        if self.dealer is not None:
            self.dealer.reset()
        for i, env in enumerate(self.envs):
            self._obs[i], _ = env.reset(**{"seed": None if seed is None else seed + i, **self._next_episode(i)})
        self.steps[:] = 0
        return self.observations()

    def restart(self, idx: np.ndarray) -> None:
        for i in np.asarray(idx, dtype=np.int64).tolist():
            self._obs[i], _ = self.envs[i].reset(**self._next_episode(i))
            self.steps[i] = 0

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """The expert's action in the envs of ``mask`` (0 elsewhere), asked in env order, only there."""
        actions = np.zeros(self.num_envs, dtype=np.int64)
        rows = range(self.num_envs) if mask is None else np.flatnonzero(mask).tolist()
        experts = self._experts or [self.expert] * self.num_envs
        for i in rows:
            actions[i] = experts[i].act(self.envs[i])
        return actions

    def expert_of(self, i: int) -> Expert:
        """The expert that answers in env ``i`` (its own seeded copy, where the expert draws)."""
        return self._experts[i] if self._experts is not None else self.expert

    def seed_episode(self, i: int, seed: int) -> None:
        """Env ``i`` starts an episode whose expert draws come from ``seed``: an expert that overrides
        :meth:`Expert.seed` gets a copy per env (with more than one env), re-seeded here; a deterministic
        one is left as it is."""
        if type(self.expert).seed is Expert.seed:
            return
        if self.num_envs == 1:  # one env: the expert itself (a caller may hold it to read what it did)
            self.expert.seed(seed)
            return
        if self._experts is None:
            self._experts = [copy.deepcopy(self.expert) for _ in range(self.num_envs)]
        self._experts[i].seed(seed)

    def step(self, actions: np.ndarray) -> BatchStep:
        n = self.num_envs
        reward = np.zeros(n, dtype=np.float64)
        term, trunc = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        cols = {
            k: np.zeros(n, dtype=np.float64)
            for k in ("success", "spl", "episode_length", "dist_to_target", *self.metric_keys)
        }
        for i, env in enumerate(self.envs):
            self._obs[i], r, term[i], trunc[i], info = env.step(int(actions[i]))
            reward[i] = float(r)
            self.steps[i] += 1
            ended = bool(term[i] or trunc[i])
            if not ended and self._metrics_fns[i] is not None:  # what the env reports if the episode is cut now
                info = {**info, "episode_metrics": self._metrics_fns[i]()}
            for k, v in episode_metrics(info, int(self.steps[i]), self.metric_keys, failed=not ended).items():
                cols[k][i] = v
            if ended:
                self.restart(np.array([i]))
        return BatchStep(
            self.observations(),
            reward,
            term,
            trunc,
            cols.pop("success"),
            cols.pop("spl"),
            cols.pop("episode_length"),
            cols.pop("dist_to_target"),
            metrics=cols,
        )

    def observations(self) -> dict[str, np.ndarray]:
        """The envs' current observations stacked; a plain (Box) observation as ``{"obs": ...}``."""
        if isinstance(self._obs[0], dict):
            return {k: np.stack([o[k] for o in self._obs]) for k in self._obs[0]}
        return {"obs": np.stack(self._obs)}

    # ------------------------------------------------------------------ exact resume
    @property
    def can_save_state(self) -> bool:
        """Whether every env offers ``get_state()`` / ``set_state()`` (through wrappers)."""
        return all(_env_method(e, "get_state") and _env_method(e, "set_state") for e in self.envs)

    def get_state(self) -> dict:
        if not self.can_save_state:
            raise Ask4HelpError("the task's envs have no get_state()/set_state(): this loop cannot be saved")
        return {
            "envs": [_env_method(e, "get_state")() for e in self.envs],
            "cursors": list(self.cursor),
            "steps": self.steps.tolist(),
            **({} if self.dealer is None else {"deal": self.dealer.get_state()}),
        }

    def set_state(self, state: dict) -> None:
        for env, s in zip(self.envs, state["envs"], strict=True):
            _env_method(env, "set_state")(s)
        self.cursor = [int(c) for c in state["cursors"]]
        self.steps = np.array(state["steps"], dtype=np.int64)
        if self.dealer is not None:
            if "deal" in state:
                self.dealer.set_state(state["deal"])
            elif self.deal.one_env_per_group:  # a state saved before deals: each env's place in its row
                self.dealer.resume_rows(np.asarray(self.cursor, dtype=np.int64))

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _next_episode(self, i: int) -> dict:
        """The reset kwargs of env i's next scheduled episode ({} when it picks its own)."""
        self.cursor[i] += 1
        if self.dealer is None:
            return {}
        return self._reset_kwargs(self.deal.episodes[int(self.dealer.next([i])[0])])


def _env_method(env: gym.Env, name: str):
    """``env``'s method ``name``, found through gymnasium wrappers (None when it has none)."""
    try:
        fn = env.get_wrapper_attr(name)
    except AttributeError:
        return None
    return fn if callable(fn) else None


__all__ = ["PerEnvEngine"]
