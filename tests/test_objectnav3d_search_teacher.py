"""3D ObjectNav's search teacher (``envs/objectnav3d/search_expert.py``): its view table against
MiniWorld's walls, its breadth-first search against a brute force, that it does not peek at the
target before it has seen it, and that it always finds it (the DAgger teacher of ``--teacher search``)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ask4help.config import House3DConfig, Nav3DConfig
from ask4help.envs.objectnav3d.houses import Door, House, Room3D
from ask4help.envs.objectnav3d.pose_graph import END, build_pose_graph
from ask4help.envs.objectnav3d.search_expert import SearchTeacher, bfs_first_actions, cell_view_table
from ask4help.envs.objectnav3d.world import HouseWorld, horizontal_fov
from ask4help.errors import Ask4HelpError

NAV = Nav3DConfig()
HFOV = horizontal_fov(NAV)


def two_rooms() -> House:
    """Two 3 m x 3 m rooms side by side, joined by a doorway at z = 1.75 m (cells 6 | 7 on x)."""
    rooms = (
        Room3D(0, 0, 6, 6, "brick_wall", "wood_planks", "ceiling_tiles"),
        Room3D(6, 0, 12, 6, "drywall", "floor_tiles_bw", "ceiling_tiles"),
    )
    return House(
        "built-two", 12, 6, rooms, (Door(0, 1, True, 6, 3.5),), objects=((4.5, 1.0, 0, 0.0), (1.0, 1.0, 6, 0.0))
    )


@pytest.fixture(scope="module")
def world_graph():
    w = HouseWorld(NAV, House3DConfig())
    w.build(two_rooms())
    yield w, build_pose_graph(w, NAV, HFOV)
    w.close()


@pytest.mark.slow
def test_view_table_respects_walls_field_of_view_and_range(world_graph):
    world, graph = world_graph
    view = cell_view_table(world, graph, HFOV, sight_range=4.0)
    d = graph.depth

    def cell(i, j):
        return i * d + j

    # facing +x (heading 0) from (2, 3) in the first room: the cells ahead in its room are in view,
    # the cells behind it are not, and the second room is hidden behind the dividing wall except
    # through the doorway (z from 1.25 to 2.25 m)
    assert graph.free[2, 3] and graph.free[5, 3]
    p = graph.index(2, 3, 0)
    assert view[p, cell(2, 3)] and view[p, cell(4, 3)] and view[p, cell(5, 2)]
    assert view[p, cell(8, 2)]  # through the doorway
    assert not view[p, cell(1, 3)] and not view[p, cell(0, 3)]  # behind
    assert not view[p, cell(7, 1)] and not view[p, cell(8, 0)]  # behind the wall x = 3 m
    assert not view[graph.index(2, 3, 2), cell(4, 3)]  # facing the other way
    # from in front of the doorway, facing it, the cells just through it are in view
    q = graph.index(5, 3, 0)
    assert view[q, cell(6, 3)] and view[q, cell(7, 3)]
    # the range: nothing farther than 4 m, and a shorter range sees a subset
    short = cell_view_table(world, graph, HFOV, sight_range=1.5)
    assert (short <= view).all() and short.sum() < view.sum()
    ci, cj = np.divmod(np.arange(graph.width * d), d)
    for p in graph.free_poses()[::7]:
        i, j, _ = graph.pose(p)
        far = np.hypot(ci - i, cj - j) * graph.step > 4.0 + 1e-9
        assert not view[p, far].any() and view[p, cell(i, j)]
    # cells off the lattice's free area see nothing
    blocked = np.flatnonzero(~np.repeat(graph.free.reshape(-1), 4))
    assert not view[blocked].any()


def test_bfs_first_actions_matches_brute_force():
    rng = np.random.default_rng(0)
    n = 40
    next_pose = rng.integers(0, n, size=(n, 3))
    dist, first = bfs_first_actions(next_pose, 0)
    # brute force: the shortest action sequences from pose 0, by increasing length, first in
    # lexicographic order of actions is one of the shortest; check distances and that first is a
    # first action of some shortest path
    for target in range(n):
        best = None
        for length in range(1, 8):
            for seq in itertools.product(range(3), repeat=length):
                p = 0
                for a in seq:
                    p = next_pose[p, a]
                if p == target:
                    best = length
                    break
            if best is not None:
                break
        if target == 0:
            assert dist[0] == 0 and first[0] == -1
        elif best is None:
            assert dist[target] == -1 or dist[target] >= 8
        else:
            assert dist[target] == best
            # following `first` and then shortest paths reaches the target in `best` actions
            p = next_pose[0, first[target]]
            assert bfs_first_actions(next_pose, p)[0][target] == best - 1


def _trajectory(env, teacher, episode, steps=40):
    """Reset to ``episode`` and follow the teacher; the (pose, action) pairs."""
    env.reset(options={"episode": episode})
    out = []
    for _ in range(steps):
        a = teacher.act(env)
        out.append((env.pose_index, a))
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return out


@pytest.mark.slow
def test_teacher_does_not_peek_and_finds_every_target():
    """Before it has seen a target, its actions cannot depend on where the target is: the same start
    with another target category gives the same actions until one of them is sighted. It finds the
    target on every episode, and takes the expert's way once it has seen it."""
    from dataclasses import replace

    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
    from ask4help.envs.objectnav3d.episodes import load_episodes

    env = ObjectNav3DEnv("val")
    teacher = SearchTeacher()
    compared = differed = 0
    for episode in load_episodes("val")[:40:4]:  # 10 episodes, 10 houses
        env.reset(options={"episode": episode})
        tables = teacher.tables(env.unwrapped)
        others = [c for c in env.unwrapped.house.categories if c != episode.category]
        other = replace(episode, category=others[0], episode_id=episode.episode_id + "-other")
        env.reset(options={"episode": other})
        sighted_other = teacher.tables(env.unwrapped).target_view[other.category]
        a = _trajectory(env, teacher, episode)
        b = _trajectory(env, teacher, other)
        sighted = tables.target_view[episode.category]
        for (pa, xa), (pb, xb) in zip(a, b):
            if sighted[pa] or sighted_other[pb]:
                break
            assert (pa, xa) == (pb, xb)
            compared += 1
        differed += a != b
        # once sighted, the expert's action; End only at a success pose
        seen = False
        for p, x in a:
            seen = seen or bool(sighted[p])
            if seen:
                assert x == env.graph.expert_actions(episode.category)[p]
            if x == END:
                assert env.graph.is_success(p, episode.category)
    assert compared >= 10 and differed >= 5  # the rule was exercised, and the targets do matter after sighting
    # it finds the target: every episode of the first val houses succeeds
    lengths = []
    for episode in load_episodes("val")[:30]:
        env.reset(options={"episode": episode})
        while True:
            _, _, term, trunc, info = env.step(teacher.act(env))
            if term or trunc:
                break
        assert info["episode_metrics"]["success"] == 1.0
        lengths.append(info["episode_metrics"]["episode_length"])
        assert lengths[-1] >= episode.shortest_path_length  # never shorter than the shortest path
    assert np.mean(lengths) > np.mean([e.shortest_path_length for e in load_episodes("val")[:30]])
    env.close()


@pytest.mark.slow
def test_teacher_memory_is_per_episode():
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
    from ask4help.envs.objectnav3d.episodes import load_episodes

    env = ObjectNav3DEnv("val")
    teacher = SearchTeacher()
    episode = load_episodes("val")[0]
    first = _trajectory(env, teacher, episode)
    again = _trajectory(env, teacher, episode)  # a reset forgets what the last episode saw
    assert first == again
    env.close()


def test_unknown_teacher_is_refused_with_the_choices(tmp_path, run_cli):
    from ask4help.tasks import get_task

    with pytest.raises(Ask4HelpError, match="expected one of: expert, search"):
        get_task("objectnav3d").make_teacher("oracle")
    with pytest.raises(Ask4HelpError, match="expected one of: expert$"):
        get_task("objectnav").check_teacher("search")
    assert isinstance(get_task("objectnav3d").make_teacher("search"), SearchTeacher)
    out = tmp_path / "run"
    code, _, err = run_cli(
        "train-agent", "--task", "objectnav3d", "--algo", "dagger", "--teacher", "oracle", "--out", str(out)
    )
    assert code != 0 and "expected one of: expert, search" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    code, _, err = run_cli("train-agent", "--task", "objectnav3d", "--teacher", "search", "--out", str(out))
    assert code != 0 and "--teacher is an --algo dagger option" in err


@pytest.mark.slow
def test_dagger_with_the_search_teacher_records_it(tmp_path):
    import json
    from dataclasses import replace

    from ask4help.agents.dagger import train_agent_dagger
    from ask4help.tasks import get_task

    task = get_task("objectnav3d-tiny")
    cfg = replace(task.agent.dagger, total_steps=128, num_envs=4, num_steps=16, num_minibatches=2, teacher="search")
    stats = train_agent_dagger(get_task("objectnav3d-tiny"), tmp_path, cfg, progress=False)
    assert stats["steps"] == 128
    run = json.loads((tmp_path / "config.json").read_text())
    assert run["dagger"]["teacher"] == "search" and run["run"]["extra"]["teacher"] == "search"
    assert run["run"]["extra"]["expert"] == "search-teacher"
    assert (tmp_path / "model.safetensors").exists()


@pytest.mark.slow
def test_dagger_replay_trains_on_the_kept_rollouts(tmp_path):
    """replay_rollouts K: each update trains on the newest rollout and up to K - 1 before it, so a
    pass makes num_minibatches x (rollouts kept) steps: 2 rollouts, 1 epoch, 2 minibatches give
    2 + 4 steps with K = 2 and 2 + 2 with K = 1; K is recorded in the run's config."""
    import json
    from dataclasses import replace

    from ask4help.agents.dagger import train_agent_dagger
    from ask4help.tasks import get_task

    task = get_task("objectnav3d-tiny")
    base = replace(task.agent.dagger, total_steps=128, num_envs=4, num_steps=16, num_minibatches=2, epochs=1)
    for k, steps in ((1, 4), (2, 6), (5, 6)):
        out = tmp_path / f"k{k}"
        stats = train_agent_dagger(get_task("objectnav3d-tiny"), out, replace(base, replay_rollouts=k), progress=False)
        assert stats["gradient_steps"] == steps, k
        assert json.loads((out / "config.json").read_text())["dagger"]["replay_rollouts"] == k


def test_random_shift_moves_each_frame_within_the_pad():
    import torch

    from ask4help.agents.dagger import random_shift

    h, w = 6, 8
    base = torch.arange(h * w, dtype=torch.int64).reshape(h, w)
    frames = torch.stack([base + 1000 * k for k in range(12)]).reshape(3, 4, h, w, 1).to(torch.int64)
    out = random_shift(frames, 2, torch.Generator().manual_seed(0))
    assert out.shape == frames.shape and out.dtype == frames.dtype
    seen = set()
    for k in range(12):
        f, o = frames.reshape(12, h, w)[k], out.reshape(12, h, w)[k]
        matches = [
            (dy, dx)
            for dy in range(-2, 3)
            for dx in range(-2, 3)
            if torch.equal(o, f[(torch.arange(h) + dy).clamp(0, h - 1)][:, (torch.arange(w) + dx).clamp(0, w - 1)])
        ]
        assert len(matches) == 1  # an in-range shift with the border repeated, of its own frame
        seen.add(matches[0])
    assert len(seen) > 3  # frames get different offsets
    assert torch.equal(random_shift(frames, 0, torch.Generator()), frames)


def test_beta_schedule_ends_at_final_beta():
    from ask4help.agents.dagger import beta_at
    from ask4help.config import DAggerConfig

    cfg = DAggerConfig(teacher_forcing_steps=100, final_beta=0.3)
    assert [round(beta_at(cfg, s), 6) for s in (0, 50, 100, 1000)] == [1.0, 0.65, 0.3, 0.3]
    assert beta_at(DAggerConfig(teacher_forcing_steps=100), 100) == 0.0  # the default ends at 0
    assert beta_at(DAggerConfig(teacher_forcing_steps=0, final_beta=0.5), 10) == 0.5
