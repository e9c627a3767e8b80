"""A row of the batched rearrangement engine as the expert reads a ``RearrangementEnv``, and the
episode a per-env env plays for a reset seed (what the engine plays for a seed of a split)."""

from __future__ import annotations

import functools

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

    def _int(name: str):  # a property of row i of the engine's array ``name``, as an int
        return property(lambda self: int(getattr(self._e, name)[self._i]))

    def _row(name: str):  # the same, as the array's row
        return property(lambda self: getattr(self._e, name)[self._i])

    step_count = _int("steps")  # int: steps taken in this episode
    agent_dir = _int("d")
    held = _int("held")  # the kind held, -1: none
    cell_kind = _row("cell_kind")  # np.ndarray: each cell's kind
    cells = _row("cells")  # np.ndarray: each object's cell
    del _int, _row

    @property
    def agent_pos(self) -> tuple[int, int]:
        return int(self._e.x[self._i]), int(self._e.y[self._i])

    @property
    def goal_cells(self) -> tuple[tuple[int, int], ...]:
        return tuple((int(a), int(b)) for a, b in self._e.goal_cells[self._i])

    @property
    def scene(self):
        return self._e.scenes[int(self._e.scene[self._i])]

    def energies(self) -> np.ndarray:
        e = self._e
        pick = rules.pickup_energies(
            self.cells, e.goal_cells[self._i], self.held, self.agent_pos, e.cfg.energy_barrier
        )
        return np.concatenate([pick, rules.openable_energies(e.open[self._i], e.goal_open[self._i])])


@functools.lru_cache(maxsize=1 << 16)
def episode_of_seed(split: str, seed: int, cfg: RearrangementConfig = RearrangementConfig()) -> Episode:
    """The episode ``RearrangementEnv(split).reset(seed=seed)`` plays (its scene draw, then
    ``sample_episode`` with the same generator). Drawing one takes about 25 ms and lanes of many
    operating points play the same episodes, so they are kept (episodes and configs are frozen)."""
    from gymnasium.utils.seeding import np_random

    rng = np_random(int(seed))[0]
    scene_ids = split_scene_ids(split, cfg.splits)
    return sample_episode(scene_ids[int(rng.integers(len(scene_ids)))], rng, cfg)


__all__ = ["RowView", "episode_of_seed"]
