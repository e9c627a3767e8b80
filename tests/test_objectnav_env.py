"""The ObjectNav task: determinism, success rule, env checker, rendering."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.grid import Grid
from minigrid.core.world_object import Ball, Key, Wall

import ask4help.envs  # noqa: F401  (registers the gymnasium ids)
from ask4help.config import ObjectNavConfig
from ask4help.envs.objectnav.categories import CATEGORIES, category_index
from ask4help.envs.objectnav.env import ObjectNavEnv
from ask4help.envs.objectnav.episodes import Episode, generate_episodes, load_episodes
from ask4help.envs.objectnav.pose_tables import END, MOVE_AHEAD, ROTATE_LEFT, compute_pose_tables
from ask4help.envs.objectnav.scenes import Scene, load_scene, split_scene_ids
from ask4help.errors import Ask4HelpError

RED_BALL = category_index("red ball")
BLUE_KEY = category_index("blue key")


def test_splits_mirror_robothor():
    assert len(split_scene_ids("train")) == 60
    assert len(split_scene_ids("train-agent")) == 45 and len(split_scene_ids("train-ask")) == 15
    assert set(split_scene_ids("train-agent")).isdisjoint(split_scene_ids("train-ask"))
    assert len(split_scene_ids("val")) == 15 and len(split_scene_ids("test")) == 15
    assert len(CATEGORIES) >= 8


def test_calib_scenes_are_new_scenes_of_the_same_generator():
    """``calib``: 20 scenes no other split has, as varied as val's, 400 episodes; ids validate like the others."""
    from ask4help.envs.objectnav.scenes import parse_scene_id

    calib = split_scene_ids("calib")
    assert calib == [f"calib-{i}" for i in range(20)]
    others = {
        sid: load_scene(sid).grid.encode().tobytes()
        for split in ("train", "val", "test")
        for sid in split_scene_ids(split)
    }
    mine = [load_scene(sid).grid.encode().tobytes() for sid in calib]
    assert len(set(mine)) == 20 and set(mine).isdisjoint(others.values())
    assert parse_scene_id("calib-19") == ("calib", 19)
    with pytest.raises(Ask4HelpError, match="calib-20"):
        parse_scene_id("calib-20")
    episodes = load_episodes("calib")
    assert len(episodes) == 400 and {e.scene_id for e in episodes} == set(calib)


def test_scene_is_fixed_by_its_id():
    a, b = load_scene.__wrapped__("val-3"), load_scene.__wrapped__("val-3")
    assert np.array_equal(a.grid.encode(), b.grid.encode()) and a.objects == b.objects
    assert not np.array_equal(a.grid.encode(), load_scene("val-4").grid.encode())
    scene = load_scene("train-7")
    assert len(scene.categories) == ObjectNavConfig().scene.categories_per_scene


def test_shipped_episode_lists_equal_a_fresh_generation():
    for split in ("val", "test"):
        shipped = load_episodes(split)
        assert len(shipped) == 300
        assert shipped == generate_episodes(split)
        scenes = {e.scene_id for e in shipped}
        assert scenes == set(split_scene_ids(split))
        for e in shipped:  # the target is present; other categories are distractors
            assert e.category in load_scene(e.scene_id).categories


def test_same_seed_same_episodes_and_observations():
    def rollout(seed):
        env = ObjectNavEnv(split="train-agent")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        frames, ids = [obs["image"]], [env.episode.episode_id]
        for _ in range(600):
            obs, _, term, trunc, _ = env.step(int(rng.integers(4)))
            frames.append(obs["image"])
            if term or trunc:
                obs, _ = env.reset()
                ids.append(env.episode.episode_id)
        return np.stack(frames), ids

    f1, i1 = rollout(5)
    f2, i2 = rollout(5)
    f3, i3 = rollout(6)
    assert np.array_equal(f1, f2) and i1 == i2 and len(i1) > 3
    assert i1 != i3


def test_env_checker_passes():
    env = gym.make("ask4help/ObjectNav-v0", render_mode="rgb_array").unwrapped
    check_env(env)
    check_env(gym.make("ask4help/ObjectNav-Tiny-v0").unwrapped)


def test_observation_renderings():
    env = ObjectNavEnv(split="val", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (7, 7, 3) and obs["target"] == env.episode.category
    top, ego = env.render_topdown(tile_size=8), env.render_egocentric(tile_size=8)
    size = env.cfg.scene.size
    assert top.shape == (size * 8, size * 8, 3) and ego.shape == (7 * 8, 7 * 8, 3)
    assert env.render().shape == (size * 32, size * 32, 3)


def test_invalid_action_is_a_clear_error():
    env = ObjectNavEnv(split="val")
    env.reset(seed=0)
    with pytest.raises(Ask4HelpError, match="action 7"):
        env.step(7)


# ----------------------------------------------------------------- success edge cases
def _room(objects, walls=()):
    grid = Grid(7, 7)
    grid.wall_rect(0, 0, 7, 7)
    for x, y in walls:
        grid.set(x, y, Wall())
    for x, y, obj, _ in objects:
        grid.set(x, y, obj)
    return Scene("hand-made", grid, tuple((x, y, c) for x, y, _, c in objects))


def _end_at(scene, x, y, d, category=RED_BALL):
    env = ObjectNavEnv(split="val")
    tables = compute_pose_tables(scene)
    p = tables.index(x, y, d)
    length = int(tables.distance(category)[p]) + 1
    ep = Episode("hand", "val-0", x, y, d, category, length)
    env.reset(options={"episode": ep, "scene": scene})
    _, reward, terminated, _, info = env.step(END)
    assert terminated
    return info["episode_metrics"]["success"] == 1.0


# headings: 0 east(+x), 1 south(+y), 2 west(-x), 3 north(-y)
def test_end_facing_the_target_succeeds():
    scene = _room([(3, 3, Ball("red"), RED_BALL)])
    assert _end_at(scene, 3, 4, 3)  # ball straight ahead
    assert _end_at(scene, 2, 3, 3)  # ball beside the agent, in its view's bottom row
    assert _end_at(scene, 2, 4, 3)  # diagonal front, nothing occluding


def test_end_with_target_behind_fails():
    scene = _room([(3, 3, Ball("red"), RED_BALL)])
    assert not _end_at(scene, 3, 4, 1)  # ball directly behind
    assert not _end_at(scene, 2, 4, 1)  # diagonal behind


def test_end_next_to_target_hidden_from_view_fails():
    """Adjacent but not visible: outside the view cone (behind and beside-behind the agent).

    With MiniGrid's occlusion rule a cell within one step *inside* the cone is always seen (its
    diagonal cells are seen past the corner), so success follows exactly what the agent observes:
    a diagonal target with both the cell ahead and the cell beside walled is seen, and counts."""
    scene = _room([(3, 3, Ball("red"), RED_BALL)], walls=[(2, 3), (3, 4)])
    assert not _end_at(scene, 2, 4, 1)  # behind the agent, diagonally
    assert not _end_at(scene, 2, 4, 2)  # the agent faces west: the target is behind-right
    tables = compute_pose_tables(scene)
    seen = tables.obs_image[tables.index(2, 4, 3)]
    assert (seen[..., 0] == 6).any()  # 6 = MiniGrid's "ball": it is in the agent's observation
    assert _end_at(scene, 2, 4, 3)


def test_occlusion_hides_objects_behind_walls():
    walled = compute_pose_tables(_room([(3, 1, Ball("red"), RED_BALL)], walls=[(x, 3) for x in range(1, 6)]))
    open_room = compute_pose_tables(_room([(3, 1, Ball("red"), RED_BALL)]))
    assert not (walled.obs_image[walled.index(3, 5, 3)][..., 0] == 6).any()  # wall in between
    assert (open_room.obs_image[open_room.index(3, 5, 3)][..., 0] == 6).any()  # clear line of sight


def test_end_next_to_wrong_category_fails():
    scene = _room([(3, 3, Key("blue"), BLUE_KEY), (5, 5, Ball("red"), RED_BALL)])
    assert not _end_at(scene, 3, 4, 3)
    assert _end_at(scene, 3, 4, 3, category=BLUE_KEY)


def test_end_two_cells_away_fails():
    scene = _room([(3, 2, Ball("red"), RED_BALL)])
    assert not _end_at(scene, 3, 4, 3)  # visible, but two cells away


def test_success_table_matches_minigrid_visibility():
    """The precomputed success rule equals MiniGrid's own agent_sees at every pose."""
    env = ObjectNavEnv(split="val")
    env.reset(seed=3)
    tables, cat = env.tables, env.episode.category
    for p in tables.free_poses():
        env._set_pose(int(p))
        x, y = env.agent_pos
        direct = any(
            c == cat and max(abs(ox - x), abs(oy - y)) == 1 and env.agent_sees(ox, oy)
            for ox, oy, c in tables.scene.objects
        )
        assert bool(tables.is_success(p, cat)) == direct


def test_step_limit_truncates_and_reward_shapes():
    env = ObjectNavEnv(split="val")
    env.reset(seed=0)
    d0 = env.distance_to_target
    total_shaping, truncated = 0.0, False
    for t in range(env.max_steps):
        _, r, term, truncated, info = env.step(ROTATE_LEFT if t % 2 else MOVE_AHEAD)
        assert not term
        total_shaping += r - env.cfg.reward.step_penalty
    assert truncated and info["episode_metrics"]["success"] == 0.0
    expected = env.cfg.reward.shaping_weight * (d0 - env.distance_to_target)
    assert total_shaping == pytest.approx(expected)
