"""3D ObjectNav env: collisions, the success geometry (within distance and in view, checked against
MiniWorld's rendering), determinism of scenes and episodes, the versioned lists, state round trips,
gymnasium's env checker and the task's command-line use."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest

from ask4help.config import House3DConfig, Nav3DConfig, ObjectNav3DConfig
from ask4help.envs.objectnav3d.houses import Door, House, Room3D
from ask4help.envs.objectnav3d.pose_graph import MOVE_AHEAD, ROTATE_LEFT, build_pose_graph, sees
from ask4help.envs.objectnav3d.world import HouseWorld, horizontal_fov

NAV = Nav3DConfig()
HFOV = horizontal_fov(NAV)


@pytest.fixture(scope="module")
def world():
    w = HouseWorld(NAV, House3DConfig())
    yield w
    w.close()


@pytest.mark.slow
def test_textures_load_as_miniworld_loads_them(world):
    """The Pillow loader (``gl.py``) uploads the same pixels as MiniWorld's own ``Texture.load``."""
    from miniworld.utils import get_file_path
    from pyglet import gl as pgl

    from ask4help.envs.objectnav3d import gl as task_gl

    def pixels(tex):
        data = (pgl.GLubyte * (tex.width * tex.height * 4))()
        pgl.glBindTexture(pgl.GL_TEXTURE_2D, tex.id)
        pgl.glGetTexImage(pgl.GL_TEXTURE_2D, 0, pgl.GL_RGBA, pgl.GL_UNSIGNED_BYTE, data)
        pgl.glBindTexture(pgl.GL_TEXTURE_2D, 0)
        return np.frombuffer(data, dtype=np.uint8).reshape(tex.height, tex.width, 4)

    world.shadow_window.switch_to()
    path = get_file_path("textures", "cardboard_4", "png")  # a small one: MiniWorld's loader is slow
    ours, theirs = task_gl.opengl.Texture.load(path), task_gl.miniworld_texture_load(path)
    assert (ours.width, ours.height) == (theirs.width, theirs.height) == (256, 256)
    assert np.array_equal(pixels(ours), pixels(theirs))


def test_camera_sees_90_degrees_across():
    assert HFOV == pytest.approx(90.0, abs=0.01)  # four headings cover every direction


def wall_house() -> House:
    """Two rooms with a red ball (category 0) 0.5 m behind their dividing wall (x = 3 m)."""
    rooms = (
        Room3D(0, 0, 6, 6, "drywall", "wood_planks", "ceiling_tiles"),
        Room3D(6, 0, 12, 6, "drywall", "wood_planks", "ceiling_tiles"),
    )
    return House("built-wall", 12, 6, rooms, (Door(0, 1, True, 6, 4.5),), objects=((3.5, 1.5, 0, 0.0),))


def _frame_without_target(world, house, i, j, h):
    world.build(House(house.scene_id + "-empty", house.width, house.depth, house.rooms, house.doors))
    world.place(i, j, h)
    frame = world.render_frame()
    world.build(house)
    return frame


def _target_pixels(world, house, i, j, h) -> int:
    """How many pixels of the frame at (i, j, h) the target object changes (rendered with and without it)."""
    world.build(house)
    world.place(i, j, h)
    with_target = world.render_frame()
    without = _frame_without_target(world, house, i, j, h)
    return int((np.abs(with_target.astype(int) - without.astype(int)).sum(-1) > 30).sum())


@pytest.mark.slow
def test_success_needs_the_target_within_distance_and_in_view(world):
    house = wall_house()
    world.build(house)
    graph = build_pose_graph(world, NAV, HFOV)
    s = NAV.step
    ball = np.array([3.5, 1.5])
    success = graph.success[0]
    assert success.any()
    for p in graph.free_poses():
        i, j, h = graph.pose(p)
        xz = np.array([(i + 0.5) * s, (j + 0.5) * s])
        rel = ball - xz
        dist = np.linalg.norm(rel)
        angle = h * np.pi / 2
        bearing = np.degrees(np.arccos(rel @ np.array([np.cos(angle), -np.sin(angle)]) / dist))
        if success[p]:
            assert dist <= NAV.success_distance and bearing <= HFOV / 2 and xz[0] > 3.0  # same side of the wall
        elif dist <= NAV.success_distance and bearing <= HFOV / 2:
            assert xz[0] < 3.0  # only the wall hides it
    # the rule agrees with what the camera shows: the target's pixels are in the frame at a success
    # pose, absent at a pose within reach but facing away, and hidden by the wall across it
    i, j, h = graph.pose(int(np.flatnonzero(success)[0]))
    assert _target_pixels(world, house, i, j, h) > 50
    assert _target_pixels(world, house, i, j, (h + 2) % 4) == 0
    assert sees(world, np.array([2.75, 1.25]), 0, 0, NAV, HFOV) is False  # 0.79 m away, in the cone, behind the wall
    assert _target_pixels(world, house, 5, 2, 0) == 0
    # within the cone and visible, but too far: not a success
    assert not success[graph.index(10, 1, 2)] and _target_pixels(world, house, 10, 1, 2) > 0


@pytest.mark.slow
def test_move_ahead_into_a_wall_or_object_stays_put(world):
    house = wall_house()
    world.build(house)
    graph = build_pose_graph(world, NAV, HFOV)
    # facing the outer wall (-z) from the first free row: MiniWorld's move_agent refuses, so do we
    p = graph.index(2, 1, 1)
    assert graph.free[2, 1] and graph.next_pose[p, MOVE_AHEAD] == p
    world.place(2, 1, 1)
    assert world.move_agent(NAV.step, 0.0) is False
    # facing the ball from the cell below it: blocked by the object
    assert not graph.free[7, 2] and graph.next_pose[graph.index(7, 1, 3), MOVE_AHEAD] == graph.index(7, 1, 3)
    # through the doorway (x = 3 m at z = 2.25 m): free on both sides, MoveAhead crosses
    assert graph.next_pose[graph.index(5, 4, 0), MOVE_AHEAD] == graph.index(6, 4, 0)
    assert graph.next_pose[p, ROTATE_LEFT] == graph.index(2, 1, 2)


@pytest.mark.slow
def test_scenes_and_episodes_are_deterministic():
    from ask4help.envs.objectnav3d import scenes
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    cfg = ObjectNav3DConfig()
    a = scenes.load_house("train-5", cfg)
    scenes.load_house.cache_clear()
    assert scenes.load_house("train-5", cfg) == a
    assert scenes.load_house("train-6", cfg) != a
    assert len({r.wall_tex for h in (scenes.load_house(f"train-{k}", cfg) for k in range(6)) for r in h.rooms}) > 2
    e1, e2 = ObjectNav3DEnv("train-agent"), ObjectNav3DEnv("train-agent")
    for seed in (3, 4):
        o1, i1 = e1.reset(seed=seed)
        o2, i2 = e2.reset(seed=seed)
        assert i1 == i2 and np.array_equal(o1["rgb"], o2["rgb"]) and o1["target"] == o2["target"]
        assert e1.get_state() == e2.get_state()
        for action in (0, 1, 0, 2, 0):
            s1, s2 = e1.step(action), e2.step(action)
            assert np.array_equal(s1[0]["rgb"], s2[0]["rgb"]) and s1[1:] == s2[1:]
    # two envs in one process each draw their own house (MiniWorld's display list is per world here)
    frame = e1.render_frame()
    e2.reset(options={"episode": scenes_episode("val", 1)})
    e1.set_state(e1.get_state())
    assert np.array_equal(e1.render_frame(), frame)
    assert not np.array_equal(e2.render_frame(), frame)
    e1.close()
    e2.close()


def scenes_episode(split, k):
    from ask4help.envs.objectnav3d.episodes import load_episodes

    return load_episodes(split)[k * 20]


@pytest.mark.slow
def test_versioned_lists_regenerate_identically():
    """The shipped val/test lists are the generator's output (the first scenes of each, regenerated
    here; ``write_fixed_lists`` rewrites all), under the config they record."""
    from dataclasses import replace
    from importlib import resources

    from ask4help.config import config_hash
    from ask4help.envs.objectnav3d.episodes import generate_episodes

    cfg = ObjectNav3DConfig()
    for split in ("val", "test"):
        data = json.loads(
            (resources.files("ask4help") / "data" / "episodes" / "objectnav3d" / f"{split}.json").read_text()
        )
        assert data["config_hash"] == config_hash(cfg) and len(data["episodes"]) == 300
        # the generator's first two scenes: the same episodes (a split's scenes do not depend on its size)
        fewer = replace(cfg, splits=replace(cfg.splits, n_val=2, n_test=2))
        fresh = [asdict(e) for e in generate_episodes(split, fewer)]
        assert fresh == data["episodes"][:40]
        assert all(e["shortest_path_length"] >= cfg.splits.min_start_distance + 1 for e in data["episodes"])


@pytest.mark.slow
def test_state_round_trip_continues_exactly():
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    env, other = ObjectNav3DEnv("val"), ObjectNav3DEnv("train-ask")
    env.reset(options={"episode": scenes_episode("val", 2)})
    for action in (1, 0, 0, 2):
        env.step(action)
    state = json.loads(json.dumps(env.get_state()))  # JSON-able
    other.set_state(state)
    assert other.pose_index == env.pose_index and other.step_count == env.step_count
    for action in (0, 1, 0, 3):
        a, b = env.step(action), other.step(action)
        assert np.array_equal(a[0]["rgb"], b[0]["rgb"]) and a[1:] == b[1:]
    assert a[2] and "episode_metrics" in a[4]
    assert set(a[4]["episode_metrics"]) == {"success", "spl", "episode_length", "dist_to_target"}
    env.close()
    other.close()


def test_steps_with_observations_off_keep_the_view_and_move_the_state():
    """``observations_off()`` (the oracle's takeovers): the same rewards, infos and poses as normal
    steps, without a new frame; after it, steps draw frames again."""
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    env, other = ObjectNav3DEnv("val"), ObjectNav3DEnv("val")
    start = {"episode": scenes_episode("val", 2)}
    first, _ = env.reset(options=start)
    other.reset(options=start)
    with env.observations_off():
        for action in (1, 0, 1, 0):
            a, b = env.step(action), other.step(action)
            assert a[0]["rgb"] is not b[0]["rgb"] and np.array_equal(a[0]["rgb"], first["rgb"])
            assert a[1:] == b[1:] and env.pose_index == other.pose_index
    assert not np.array_equal(b[0]["rgb"], first["rgb"])  # the view did change: it was held
    a, b = env.step(0), other.step(0)
    assert np.array_equal(a[0]["rgb"], b[0]["rgb"]) and a[1:] == b[1:]
    env.close()
    other.close()


@pytest.mark.slow
def test_gymnasium_env_checker_and_render():
    from gymnasium.utils.env_checker import check_env

    from ask4help.config import ObjectNav3DConfig
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    env = ObjectNav3DEnv("train-agent", config=ObjectNav3DConfig.tiny(), render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs["rgb"].shape == (60, 80, 3) and obs["rgb"].dtype == np.uint8 and obs["rgb"].std() > 5
    top = env.render()
    assert top.shape == (NAV.map_size, NAV.map_size, 3) and top.dtype == np.uint8
    assert env.render_egocentric().shape == (240, 320, 3)
    from ask4help.evaluation.frames import views  # what replays and the human page draw

    ego, top = views(env, 16)
    assert ego.shape == (120, 160, 3) and top.shape == (96, 96, 3)  # 16 px per lattice cell, 6 x 6 cells
    env.close()


@pytest.mark.slow
def test_evaluate_command_runs_the_task_through_the_task_interface(run_cli):
    code, out, err = run_cli("evaluate", "--task", "objectnav3d", "--helper", "expert", "--episodes", "5", "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["task"] == "objectnav3d" and data["episodes"] == 5
    assert data["success"] == 1.0 and data["spl"] == 1.0 and data["expert_proportion"] == 1.0
    code, out, err = run_cli(
        "evaluate", "--task", "objectnav3d-tiny", "--helper", "expert", "--split", "test", "--json"
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["episodes"] == 10 and data["success"] == 1.0  # the tiny task's fixed list: 2 scenes x 5


@pytest.mark.slow
def test_built_in_agent_steps_on_frames():
    import torch

    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
    from ask4help.rl.torch_helpers import default_obs_to_tensor
    from ask4help.tasks.objectnav3d import OBJECTNAV3D_TINY

    env = ObjectNav3DEnv("train-agent", config=OBJECTNAV3D_TINY.config)
    obs, _ = env.reset(seed=1)
    agent = OBJECTNAV3D_TINY.new_agent(env)
    batch = default_obs_to_tensor({k: np.stack([v, v]) for k, v in obs.items()}, "cpu")
    out = agent.step(batch, agent.initial_state(2), torch.ones(2, dtype=torch.bool))
    assert out.logits.shape == (2, 4) and out.beliefs.shape == (2, agent.belief_size)
    assert sum(p.numel() for p in agent.parameters()) * 4 < 5 * 2**20  # < 5 MB as float32
    env.close()


_FORKED_RENDER = """
import multiprocessing as mp
from ask4help.envs.objectnav3d.batched import scene_frames
from ask4help.config import ObjectNav3DConfig

cfg = ObjectNav3DConfig.tiny()
def child(scene):
    return int(scene_frames(scene, cfg).shape[0])
with mp.get_context("fork").Pool(2) as pool:
    print(pool.map_async(child, ["val-0", "val-1"]).get(timeout=60))
"""


@pytest.mark.slow
def test_forked_workers_render_on_a_fresh_machine(tmp_path):
    """Workers forked from a process that imported the 3D task render their frames with an empty
    Mesa shader cache (a fresh machine's): with the cache on they hung on their first frame
    (``gl.py``); ``calibrate``/``sweep --workers`` fork such workers."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MESA_SHADER_CACHE_DISABLE", "MESA_SHADER_CACHE_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path)  # no cached shaders
    r = subprocess.run([sys.executable, "-c", _FORKED_RENDER], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    counts = json.loads(r.stdout.strip())
    assert len(counts) == 2 and min(counts) > 0


def _frames_shape(scene: str) -> tuple:
    from ask4help.envs.objectnav3d.batched import scene_frames

    return scene_frames(scene, ObjectNav3DConfig.tiny()).shape


def _no_render(*args, **kwargs):
    raise AssertionError("a forked worker rendered a scene the driver had warmed")


@pytest.mark.slow
def test_a_warmed_split_is_rendered_once_and_workers_forked_after_it_look_it_up(monkeypatch):
    """``warm_split`` (the engine's ``EngineSpec.warm``, before a sweep's or a calibration's workers
    fork): each scene rendered once over the workers, kept here with the frames a lazy render gives,
    and a worker forked afterwards renders nothing."""
    from ask4help.envs.objectnav3d import batched
    from ask4help.envs.objectnav3d.scenes import split_scene_ids
    from ask4help.evaluation.executor import ForkedExecutor

    from toy_envs import warmed_cache

    cfg = ObjectNav3DConfig.tiny()
    scenes = split_scene_ids("val", cfg.splits)
    frames = warmed_cache(monkeypatch, batched, "_FRAMES", "objectnav3d-tiny", "cached")
    assert sorted(s for s, _ in frames) == sorted(scenes)
    for s in scenes:
        kept = batched._FRAMES[(s, cfg)]
        assert not kept.flags.writeable and np.array_equal(kept, batched.render_scene(s, cfg))
    monkeypatch.setattr(batched, "render_scene", _no_render)
    shapes = list(ForkedExecutor(2).map(_frames_shape, scenes))
    assert shapes == [batched._FRAMES[(s, cfg)].shape for s in scenes]


def test_looked_up_observations_are_the_rendered_ones(monkeypatch):
    """``lookup_observations()`` (the oracle's traces): the same observations, rewards and infos as
    rendering them, with no render of the env's own; after it, the env renders again."""
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    cfg = ObjectNav3DConfig.tiny()
    env, other = ObjectNav3DEnv("val", cfg), ObjectNav3DEnv("val", cfg)
    with env.lookup_observations():
        monkeypatch.setattr(env, "render_frame", _no_render)
        a, b = env.reset(seed=3)[0], other.reset(seed=3)[0]
        assert np.array_equal(a["rgb"], b["rgb"]) and a["target"] == b["target"]
        for action in (1, 0, 2, 0, 0, 1, 0, 2, 0):
            a, b = env.step(action), other.step(action)
            assert np.array_equal(a[0]["rgb"], b[0]["rgb"]) and a[1:] == b[1:] and a[0]["rgb"].flags.writeable
    monkeypatch.undo()
    a, b = env.step(1), other.step(1)
    assert np.array_equal(a[0]["rgb"], b[0]["rgb"]) and a[1:] == b[1:]
    env.close()
    other.close()


def test_the_oracles_traces_look_observations_up_and_are_the_rendered_ones(monkeypatch):
    """The oracle's traces on 3D envs look their observations up (no env renders one) and are the
    traces of envs that render them."""
    import json
    from contextlib import nullcontext

    import torch

    from ask4help.agents.base import freeze
    from ask4help.agents.objectnav3d_agent import build_objectnav3d_agent
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv
    from ask4help.evaluation import oracle
    from ask4help.help.problem import HelpProblem
    from ask4help.help.train import HelpSetup
    from ask4help.tasks import get_task

    task = get_task("objectnav3d-tiny")
    torch.manual_seed(0)
    agent = freeze(build_objectnav3d_agent(task.env("val")))  # untrained: episodes fail, are taken over
    prob = HelpProblem(task, HelpSetup(task="objectnav3d-tiny"), agent)
    jobs = [(0, e, i) for i, e in enumerate(task.episodes("val")[:3])]
    rendered = []
    real = ObjectNav3DEnv.render_frame
    monkeypatch.setattr(ObjectNav3DEnv, "render_frame", lambda self: rendered.append(1) or real(self))
    looked_up = oracle.trace_lanes(prob, jobs, "val")
    assert not rendered
    monkeypatch.setattr(oracle, "all_envs", lambda envs, name: nullcontext())
    plain = oracle.trace_lanes(prob, jobs, "val")
    assert rendered and json.dumps([t.__dict__ for t in looked_up]) == json.dumps([t.__dict__ for t in plain])
    assert any(t.rescued is not None for t in plain)


def test_env_hooks_are_found_through_wrappers_and_left_however_the_block_ends():
    """``envs.hooks``: a wrapped env's hook is entered for the block and left after it, an error
    included; an env without it gets a no-op; an unknown hook name is refused."""
    import gymnasium as gym

    from ask4help.envs.hooks import all_envs, env_context
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    env = ObjectNav3DEnv("val", ObjectNav3DConfig.tiny())
    wrapped = gym.wrappers.RecordEpisodeStatistics(env)
    wrapped.reset(seed=0)
    with pytest.raises(RuntimeError), all_envs([wrapped, gym.make("CartPole-v1")], "lookup_observations"):
        assert env._looked_up
        raise RuntimeError("the block failed")
    assert not env._looked_up
    with env_context(wrapped, "observations_off"):
        assert env._held_obs is not None
    with pytest.raises(ValueError, match="unknown env hook"):
        env_context(env, "render_faster")
    env.close()
