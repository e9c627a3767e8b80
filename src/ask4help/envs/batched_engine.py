"""What a batched task engine offers the batched help loop (:mod:`ask4help.help.batched_loop`).

A batched engine holds every env of a run as rows of arrays and steps them all at once (ObjectNav's
is :class:`~ask4help.envs.objectnav.batched.BatchedObjectNav`, rearrangement's
:class:`~ask4help.envs.rearrangement.batched.BatchedRearrangement`). A task offers one through
``Task.make_batched_engine``; the help loop and training then run with no Python per env step.
Everything is a NumPy array over the ``num_envs`` envs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class BatchStep:
    """One batched step (arrays over the N envs)."""

    obs: dict[str, np.ndarray]  # after autoreset: the next episode's first observation where done
    reward: np.ndarray  # float64: the task's own reward of the step
    terminated: np.ndarray
    truncated: np.ndarray
    # metrics of the episodes that ended here (valid where terminated | truncated); episode_length
    # and dist_to_target are given for every env (the steps taken, the distance after this step).
    # A task without a single shortest path or target distance (rearrangement) gives NaN there
    success: np.ndarray
    spl: np.ndarray
    episode_length: np.ndarray
    dist_to_target: np.ndarray
    # the task's own episode metrics (its ``Task.metric_keys``, the engine's ``metric_keys``), float64,
    # given for every env: the values after this step (the help loop reads them where an episode ends
    # or is cut by its step limit, as the reference loop asks a per-env env for its metrics then)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    # the observations every env saw before the autoreset (rows valid where terminated | truncated),
    # for a trainer that bootstraps a truncated episode from V(final observation); None when no
    # episode ended at this step
    final_obs: dict[str, np.ndarray] | None = None


class BatchedEngine(Protocol):
    """The batched env contract. Episodes autoreset inside :meth:`step` (SAME_STEP).

    Optional, for an engine whose observation is fixed by a small integer (a static world: pose and
    target): ``num_observation_ids``, ``observation_ids() -> (N,)`` and ``observations_of(ids) ->
    dict`` with ``observations_of(observation_ids()) == observations()``. The batched help loop then
    looks the frozen agent's encoder features up per id (:mod:`ask4help.agents.feature_cache`)."""

    num_envs: int
    num_actions: int
    max_steps: int  # the episode step limit (the help loop's horizon for its elapsed-time input)
    metric_keys: tuple[str, ...]  # the keys of BatchStep.metrics (the task's own metrics; may be empty)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start every env's first episode; returns the observations (N, ...)."""

    def step(self, actions: np.ndarray) -> BatchStep: ...

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) the task expert's action in the current state of the envs of ``mask`` (every env
        when None; any value elsewhere). An expert with a memory (rearrangement's) remembers each
        query, as it does on a per-env env: the help loop asks only where the expert acts."""

    def observations(self) -> dict[str, np.ndarray]: ...

    def restart(self, idx: np.ndarray) -> None:
        """Envs ``idx`` abandon their episode and start their next one."""

    def get_state(self) -> dict: ...

    def set_state(self, state: dict) -> None: ...


class ScheduledEngine:
    """``reset`` and ``restart`` of an engine whose envs play a schedule (one episode list per env)
    or draw from a split with one generator per env. The engine provides ``split`` (None when it
    plays a schedule), ``rngs``, ``cursor`` (each env's place in its schedule), ``_rows`` (every
    env's index), ``_start(idx)`` (envs ``idx`` start their next episode) and ``observations()``."""

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Every env starts the first episode of its schedule; drawing from a split, env i's
        generator is first seeded with ``seed + i`` (when a seed is given)."""
        if self.split is not None and seed is not None:
            from gymnasium.utils.seeding import np_random

            self.rngs = [np_random(seed + i)[0] for i in range(self.num_envs)]
        self.cursor[:] = 0
        self._start(self._rows)
        return self.observations()

    def restart(self, idx: np.ndarray) -> None:
        """Envs ``idx`` leave their episode and start their next one (an episode cut from outside,
        e.g. by the help loop's step limit)."""
        self._start(np.asarray(idx, dtype=np.int64))


__all__ = ["BatchStep", "BatchedEngine", "ScheduledEngine"]
