"""A row of the batched rearrangement engine as the expert reads a ``RearrangementEnv``, and the
episode a per-env env plays for a reset seed (what the engine plays for a seed of a split)."""

from __future__ import annotations

import numpy as np

from ask4help.config import RearrangementConfig
from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.episodes import Episode, sample_episode
from ask4help.envs.rearrangement.scenes import split_scene_ids


class RowView:
    """Env i of the batch as the expert reads a ``RearrangementEnv`` (its ``unwrapped`` state)."""

    def __init__(self, engine, i: int):
        self._e, self._i = engine, i

    @property
    def unwrapped(self):
        return self

    @property
    def episode(self) -> Episode:
        return self._e.current[self._i]

    @property
    def step_count(self) -> int:
        return int(self._e.steps[self._i])

    @property
    def cell_kind(self) -> np.ndarray:
        return self._e.cell_kind[self._i]

    @property
    def agent_pos(self) -> tuple[int, int]:
        return int(self._e.x[self._i]), int(self._e.y[self._i])

    @property
    def agent_dir(self) -> int:
        return int(self._e.d[self._i])

    @property
    def goal_cells(self) -> tuple[tuple[int, int], ...]:
        return tuple((int(a), int(b)) for a, b in self._e.goal_cells[self._i])

    @property
    def held(self) -> int:
        return int(self._e.held[self._i])

    @property
    def cells(self) -> np.ndarray:
        return self._e.cells[self._i]

    @property
    def scene(self):
        return self._e.scenes[int(self._e.scene[self._i])]

    def energies(self) -> np.ndarray:
        e = self._e
        pick = rules.pickup_energies(
            self.cells, e.goal_cells[self._i], self.held, self.agent_pos, e.cfg.energy_barrier
        )
        return np.concatenate([pick, rules.openable_energies(e.open[self._i], e.goal_open[self._i])])


def episode_of_seed(split: str, seed: int, cfg: RearrangementConfig = RearrangementConfig()) -> Episode:
    """The episode ``RearrangementEnv(split).reset(seed=seed)`` plays (its scene draw, then
    ``sample_episode`` with the same generator)."""
    from gymnasium.utils.seeding import np_random

    rng = np_random(int(seed))[0]
    scene_ids = split_scene_ids(split, cfg.splits)
    return sample_episode(scene_ids[int(rng.integers(len(scene_ids)))], rng, cfg)


__all__ = ["RowView", "episode_of_seed"]
