"""3D ObjectNav: the pose graph against MiniWorld's own motion, and the expert's optimality.

The breadth-first search here is independent of the task's tables: its moves are MiniWorld's
``move_agent`` / ``turn_agent`` from each pose, and its goal test is the success rule."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from ask4help.config import House3DConfig, Nav3DConfig
from ask4help.envs.objectnav3d.houses import Door, House, Room3D
from ask4help.envs.objectnav3d.pose_graph import END, build_pose_graph, sees
from ask4help.envs.objectnav3d.world import HouseWorld, horizontal_fov

pytestmark = pytest.mark.slow

NAV = Nav3DConfig()
HFOV = horizontal_fov(NAV)


def two_rooms() -> House:
    """Two 3 m x 3 m rooms side by side (a doorway at z = 1.75 m), a barrel in the first room, a red
    ball (category 0) in the second and a blue key (category 6) in the first."""
    rooms = (
        Room3D(0, 0, 6, 6, "brick_wall", "wood_planks", "ceiling_tiles"),
        Room3D(6, 0, 12, 6, "drywall", "floor_tiles_bw", "ceiling_tiles"),
    )
    return House(
        "built-two",
        12,
        6,
        rooms,
        (Door(0, 1, True, 6, 3.5),),
        objects=((4.5, 1.0, 0, 0.0), (1.0, 1.0, 6, 0.0)),
        furniture=((2.0, 2.5, 2, 0.0),),
    )


def l_house() -> House:
    """Three rooms in an L (doorways on a vertical and a horizontal wall), a desk and a cone."""
    rooms = (
        Room3D(0, 0, 6, 6, "stucco", "marble", "ceiling_tiles"),
        Room3D(6, 0, 14, 6, "concrete", "wood", "concrete_tiles"),
        Room3D(0, 6, 6, 12, "wood", "asphalt", "ceiling_tile_noborder"),
    )
    return House(
        "built-l",
        14,
        12,
        rooms,
        (Door(0, 1, True, 6, 2.5), Door(0, 2, False, 6, 3.5)),
        objects=((6.0, 1.5, 3, 1.0), (1.5, 4.5, 8, 0.3)),
        furniture=((4.5, 2.0, 0, 0.0), (1.0, 1.0, 3, 2.0)),
    )


@pytest.fixture(scope="module")
def world():
    w = HouseWorld(NAV, House3DConfig())
    yield w
    w.close()


def _cell(world, pos) -> tuple[int, int]:
    s = world.nav.step
    return int(round(pos[0] / s - 0.5)), int(round(pos[2] / s - 0.5))


def miniworld_successors(world, free, i, j, h):
    """The poses after MoveAhead, RotateLeft, RotateRight by MiniWorld's own motion."""
    world.place(i, j, h)
    world.move_agent(world.nav.step, 0.0)
    ahead = _cell(world, world.agent.pos)
    out = [(*ahead, h)]
    for turn in (90, -90):
        world.place(i, j, h)
        world.turn_agent(turn)
        out.append((i, j, int(round(world.agent.dir / (np.pi / 2))) % 4))
    return out


def bfs_distances(world, free, category):
    """Fewest actions to a success pose of ``category`` from every free pose (BFS on the reversed
    MiniWorld motion graph)."""
    w, d = free.shape
    poses = [(i, j, h) for i in range(w) for j in range(d) if free[i, j] for h in range(4)]
    parents = {p: [] for p in poses}
    for p in poses:
        for q in miniworld_successors(world, free, *p):
            parents[q].append(p)
    s = world.nav.step
    dist = {}
    queue = deque()
    for k, (_, _, c, _) in enumerate(world.house.objects):
        if c != category:
            continue
        for i, j, h in poses:
            if sees(world, np.array([(i + 0.5) * s, (j + 0.5) * s]), h, k, world.nav, HFOV):
                dist[(i, j, h)] = 0
                queue.append((i, j, h))
    while queue:
        q = queue.popleft()
        for p in parents[q]:
            if p not in dist:
                dist[p] = dist[q] + 1
                queue.append(p)
    return dist


@pytest.mark.parametrize("make_house", [two_rooms, l_house])
def test_pose_graph_is_miniworlds_motion_and_the_expert_is_optimal(world, make_house):
    house = make_house()
    world.build(house)
    graph = build_pose_graph(world, NAV, HFOV)
    # free cells: MiniWorld's intersect at the cell centre (a cell next to a wall is blocked, the
    # doorway's cells are free)
    assert graph.free.sum() > 0 and not graph.free[0].any() and not graph.free[:, 0].any()
    # every pose's successors are exactly MiniWorld's motion
    for p in graph.free_poses():
        i, j, h = graph.pose(p)
        assert [graph.pose(q) for q in graph.next_pose[p]] == miniworld_successors(world, graph.free, i, j, h)
    for category in house.categories:
        bfs = bfs_distances(world, graph.free, category)
        dist = graph.distance(category)
        assert len(bfs) == len(graph.free_poses())  # every free pose reaches the target
        for p in graph.free_poses():
            assert dist[p] == bfs[graph.pose(p)]
        expert = graph.expert_actions(category)
        for p in graph.free_poses():
            if dist[p] == 0:
                assert expert[p] == END
            else:  # the expert's move is a step of a shortest path
                assert dist[graph.next_pose[p, expert[p]]] == dist[p] - 1


def test_expert_reaches_every_target_from_any_pose_and_mid_episode():
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
    from ask4help.envs.objectnav3d.episodes import load_episodes
    from ask4help.experts.objectnav3d import PoseGraphExpert

    env = ObjectNav3DEnv("val")
    expert = PoseGraphExpert()
    rng = np.random.default_rng(0)
    for k, episode in enumerate(load_episodes("val")[:20]):  # all of val: README (300/300)
        env.reset(options={"episode": episode})
        for _ in range(int(rng.integers(0, 15)) if k % 2 else 0):  # wander first on odd episodes
            env.step(int(rng.integers(0, 3)))
        left = env.graph.distance(episode.category)[env.pose_index] + 1
        taken = env.step_count
        while True:
            _, _, terminated, truncated, info = env.step(expert.act(env))
            if terminated or truncated:
                break
        m = info["episode_metrics"]
        assert m["success"] == 1.0 and m["dist_to_target"] == 0.0
        assert m["episode_length"] == taken + left  # the shortest way from wherever it was
        if k % 2 == 0:
            assert m["spl"] == 1.0
    env.close()
