"""The autoreset adapter: both gymnasium autoreset modes come out as one step shape."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ask4help.rl.autoreset import AutoresetAdapter  # noqa: E402

from toy_envs import BoundaryEnv, make_vec  # noqa: E402


def _run(mode: str, steps: int):
    # episodes of 2 steps: the first ends by termination, the second by truncation, ...
    ad = AutoresetAdapter(make_vec(lambda: BoundaryEnv(2, ("term", "trunc")), 1, mode)(0))
    obs = ad.reset(seed=0)
    rows = [("reset", int(obs["t"][0, 0]), bool(ad.episode_start[0]))]
    for _ in range(steps):
        valid_before = bool(ad.valid[0])
        tr = ad.step(np.zeros(1, dtype=np.int64))
        assert bool(tr.valid[0]) == valid_before
        final = None if tr.final_obs is None else int(tr.final_obs["t"][0, 0])
        rows.append(
            (
                int(tr.obs["t"][0, 0]),
                bool(tr.valid[0]),
                bool(tr.terminated[0]),
                bool(tr.truncated[0]),
                bool(tr.episode_start[0]),
                tr.final_idx.tolist(),
                final,
                tr.reward[0],
            )
        )
    ad.close()
    return rows


def test_next_step_reset_steps_are_invalid_and_the_final_obs_is_the_next_one():
    rows = _run("NextStep", 6)
    assert rows == [
        ("reset", 0, True),
        # obs, valid, term, trunc, starts, final_idx, final_obs, reward
        (1, True, False, False, False, [], None, 1.0),
        (2, True, True, False, False, [], None, 2.0),  # terminated: the final obs comes back
        (0, False, False, False, True, [], None, 0.0),  # the reset-only step
        (1, True, False, False, False, [], None, 1.0),
        (2, True, False, True, False, [], None, 2.0),  # truncated: bootstrap from this obs
        (0, False, False, False, True, [], None, 0.0),
    ]


def test_same_step_gives_the_final_obs_of_truncated_episodes():
    rows = _run("SameStep", 4)
    assert rows == [
        ("reset", 0, True),
        (1, True, False, False, False, [], None, 1.0),
        (0, True, True, False, True, [], None, 2.0),  # terminated: V = 0, no final obs needed
        (1, True, False, False, False, [], None, 1.0),
        (0, True, False, True, True, [0], 2, 2.0),  # truncated: its final obs, t = 2
    ]


def test_disabled_autoreset_is_refused():
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from ask4help.errors import Ask4HelpError

    envs = SyncVectorEnv([lambda: BoundaryEnv(2)], autoreset_mode=AutoresetMode.DISABLED)
    with pytest.raises(Ask4HelpError, match="DISABLED"):
        AutoresetAdapter(envs)
