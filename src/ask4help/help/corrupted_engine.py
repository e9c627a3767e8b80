"""CE-eps on a batched engine: the corrupted expert over the engine's own expert, drawing as
:class:`~ask4help.experts.corrupted.CorruptedExpert` draws on the per-env envs.

Where the expert acts in env ``i``, a draw of env ``i``'s generator decides whether the answer is a
uniformly random action of the corrupted expert's ``non_end_actions`` (a second draw picks it) or
the engine's expert's action, which is asked only there (an expert with a memory remembers only the
queries it answered, as the wrapped per-env expert does). The generator is the corrupted expert's
own (seeded by the evaluation, shared by the envs in env order: batch noise) until an episode seeds
its env's own (:meth:`CorruptedEngine.seed_episode`, under common random numbers, as
:meth:`~ask4help.help.per_env_engine.PerEnvEngine.seed_episode` seeds a per-env copy), so a point
with a corrupted expert gives the reference engine's rows on the task's batched engine
(``tests/test_batched_evaluation.py``).
"""

from __future__ import annotations

import numpy as np

from ask4help.experts.base import Expert
from ask4help.experts.corrupted import CorruptedExpert


def corrupts_engine_expert(task, expert) -> bool:
    """Whether ``expert`` is CE-eps over the task's own deterministic expert (what the task's batched
    engine answers with), so a :class:`CorruptedEngine` over that engine plays it exactly."""
    if not isinstance(expert, CorruptedExpert) or task.engine is None:
        return False
    inner = type(expert.expert)
    return inner.seed is Expert.seed and inner is type(task.make_expert())


class CorruptedEngine:
    """``engine`` (a batched engine with the task's expert) whose expert is ``expert``'s CE-eps."""

    def __init__(self, engine, expert: CorruptedExpert):
        self._engine, self.corrupted = engine, expert
        self.eps, self.actions = float(expert.eps), np.asarray(expert.non_end_actions)
        self._rngs: list[np.random.Generator | None] = [None] * int(engine.num_envs)

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def seed_episode(self, i: int, seed: int) -> None:
        """Env ``i`` starts an episode whose expert draws come from ``seed``."""
        self._rngs[i] = np.random.default_rng(seed)

    def expert_actions(self, mask: np.ndarray | None = None) -> np.ndarray:
        rows = range(len(self._rngs)) if mask is None else np.flatnonzero(mask).tolist()
        out = np.zeros(len(self._rngs), dtype=np.int64)
        asked = np.zeros(len(self._rngs), dtype=bool)
        for i in rows:
            rng = self._rngs[i] or self.corrupted.rng
            if rng.random() < self.eps:
                out[i] = int(rng.choice(self.actions))
            else:
                asked[i] = True
        if asked.any():
            out[asked] = self._engine.expert_actions(asked)[asked]
        return out


__all__ = ["CorruptedEngine", "corrupts_engine_expert"]
