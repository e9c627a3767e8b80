"""Rearrangement rules on constructed states: energy, Fixed Strict (with the newly-misplaced
rule), % Misplaced above 1, the snap rule of Drop, and the reach of PickUp and OpenClose."""

from __future__ import annotations

import numpy as np
import pytest

from ask4help.config import RearrangementConfig
from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.env import DROP, MOVE_AHEAD, OPEN_CLOSE, PICKUP, RearrangementEnv
from ask4help.envs.rearrangement.episodes import Episode

# cells the constructed states below use (the tiny room: interior x, y in 1..4, no furniture)
USED = {(2, 2), (3, 1), (3, 2), (3, 3), (1, 4), (4, 4), (2, 1), (1, 1)}


@pytest.fixture(scope="module")
def env():
    e = RearrangementEnv("val", config=RearrangementConfig.tiny())
    yield e
    e.close()


def _scene_id(env) -> str:
    from ask4help.envs.rearrangement.episodes import scene_for

    for sid in env.scene_ids:
        if not {(x, y) for x, y, _ in scene_for(sid, env.cfg).openables} & USED:
            return sid
    raise AssertionError("no tiny val scene keeps the openable off the test cells")


def _start(env, pose, start, goal, start_open=(False,), goal_open=(False,), held=-1):
    ep = Episode("t", _scene_id(env), *pose, tuple(start), tuple(goal), tuple(start_open), tuple(goal_open))
    env.reset(options={"episode": ep})
    if held >= 0:  # put the object in the agent's hands
        state = env.get_state()
        state["cells"][held] = [-1, -1]
        state["held"] = held
        env.set_state(state)
    return env


def test_energy_per_object():
    goals = np.array([[1, 1], [1, 1], [1, 1], [5, 5]])
    cells = np.array([[1, 1], [3, 1], [9, 9], [0, 0]])
    e = rules.pickup_energies(cells, goals, held=3, agent=(5, 5), barrier=4.0)
    # at goal 0; d=2 of B=4: 0.5 + 0.25; beyond the barrier 1; held (even over its goal) >= 0.5
    assert e.tolist() == [0.0, 0.75, 1.0, 0.5]
    assert rules.openable_energies([True, False], [True, True]).tolist() == [0.0, 1.0]


def test_fixed_strict_misplaced_and_energy_metrics():
    start = np.array([1.0, 0.0, 0.75, 0.0])
    m = rules.episode_metrics(start, np.zeros(4))
    assert m["success"] == 1.0 and m["fixed_strict"] == 1.0 and m["misplaced"] == 0.0 and m["energy"] == 0.0
    # one of two fixed, nothing disturbed: FS 0.5
    m = rules.episode_metrics(start, np.array([0.0, 0.0, 0.75, 0.0]))
    assert m["fixed_strict"] == 0.5 and m["misplaced"] == 0.5 and m["energy"] == pytest.approx(0.75 / 1.75)
    # both fixed, but an object that started in place is now misplaced: FS 0 (fixed stays 1)
    m = rules.episode_metrics(start, np.array([0.0, 0.6, 0.0, 0.0]))
    assert m["fixed_strict"] == 0.0 and m["fixed"] == 1.0 and m["success"] == 0.0
    assert m["num_newly_misplaced"] == 1.0
    # % Misplaced exceeds 1 when the agent disturbs more than it fixes
    m = rules.episode_metrics(np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.5, 1.0]))
    assert m["misplaced"] == 3.0 and m["energy"] == 2.5 and m["fixed_strict"] == 0.0


def test_drop_snaps_to_the_goal_from_the_front_diagonal(env):
    # facing east from (2, 2): front (3, 2), front-left (3, 1), front-right (3, 3)
    assert rules.snap_cells(2, 2, 0) == ((3, 2), (3, 1), (3, 3))
    _start(env, (2, 2, 0), [(1, 4), (4, 4)], [(3, 1), (4, 4)], held=0)
    assert env.energies()[0] > 0
    env.step(DROP)
    assert env.held == -1 and tuple(env.cells[0]) == (3, 1) and env.energies()[0] == 0.0


def test_drop_without_snap_lands_in_front_or_not_at_all(env):
    _start(env, (2, 2, 0), [(1, 4), (4, 4)], [(1, 1), (4, 4)], held=0)  # goal behind the agent
    env.step(DROP)
    assert env.held == -1 and tuple(env.cells[0]) == (3, 2)
    # front cell taken by the other object, goal out of reach: nothing happens
    _start(env, (2, 2, 0), [(1, 4), (3, 2)], [(1, 1), (4, 4)], held=0)
    env.step(DROP)
    assert env.held == 0 and tuple(env.cells[1]) == (3, 2)
    # goal in the snap cells but occupied: dropped in front instead
    _start(env, (2, 2, 0), [(1, 4), (3, 1)], [(3, 3), (4, 4)], held=1)
    env.step(DROP)
    assert env.held == -1 and tuple(env.cells[1]) == (3, 2)


def test_pickup_reach_is_the_facing_cell(env):
    _start(env, (2, 2, 0), [(3, 1), (4, 4)], [(1, 1), (4, 4)])  # object 0 diagonal: out of reach
    env.step(PICKUP)
    assert env.held == -1
    _start(env, (2, 2, 3), [(2, 1), (4, 4)], [(1, 1), (4, 4)])  # facing north onto (2, 1)
    env.step(PICKUP)
    assert env.held == 0 and tuple(env.cells[0]) == (-1, -1)
    before = env.get_state()
    env.step(MOVE_AHEAD)  # the lifted cell is free floor now
    assert env.agent_pos == (2, 1)
    env.set_state(before)
    # hands full: PickUp does nothing
    _start(env, (2, 2, 3), [(2, 1), (4, 4)], [(1, 1), (3, 3)], held=1)
    env.step(PICKUP)
    assert env.held == 1 and tuple(env.cells[0]) == (2, 1)


def test_open_close_reach_is_the_facing_cell(env):
    from ask4help.envs.rearrangement.expert import facing_poses

    _start(env, (1, 1, 0), [(4, 4), (2, 1)], [(4, 4), (2, 1)], start_open=(True,), goal_open=(False,))
    ox, oy, _ = env.scene.openables[0]
    pose = next(p for p in facing_poses((ox, oy)) if 1 <= p[0] <= 4 and 1 <= p[1] <= 4 and (p[0], p[1]) not in USED)
    _start(env, pose, [(4, 4), (2, 1)], [(4, 4), (2, 1)], start_open=(True,), goal_open=(False,))
    assert env.total_energy() == 1.0
    env.step(OPEN_CLOSE)
    assert env.total_energy() == 0.0 and not env.open[0]
    env.step(OPEN_CLOSE)  # a toggle: it can break a correct openable too
    assert env.total_energy() == 1.0
    _start(env, (pose[0], pose[1], (pose[2] + 2) % 4), [(4, 4), (2, 1)], [(4, 4), (2, 1)], start_open=(True,))
    env.step(OPEN_CLOSE)  # facing away: nothing
    assert env.open[0]


def test_reward_is_energy_drop_minus_the_energy_left(env):
    _start(env, (2, 2, 0), [(1, 4), (4, 4)], [(1, 1), (4, 4)], held=0)
    e0 = env.total_energy()
    total, done = 0.0, False
    for a in (DROP, 6):
        _, r, done, _, info = env.step(a)
        total += r
    e1 = env.total_energy()
    assert done and total == pytest.approx(e0 - e1 - e1)
    assert info["episode_metrics"]["episode_length"] == 2.0
