"""Replays of envs without rgb_array frames (issue 41, item 4), on users' tasks written here: a
warning and frames from the fallback (a MiniGrid-style ``get_frame``, else the observation's
image), hooks found through wrappers, a refusal where there is nothing to draw, and an
``index.html`` that names exactly the views it draws."""

from __future__ import annotations

import io
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.frames import (
    BLANK,
    FrameWarning,
    find_hook,
    frame_source,
    observation_image,
    replay_source,
    views,
)
from ask4help.experts.base import Expert
from ask4help.tasks import Task, register_task

GOAL, LIMIT, CELL = 4, 12, 8
RIGHT, DONE = 0, 1
BLUE, GREEN, YELLOW, MAGENTA = (0, 0, 255), (0, 200, 0), (250, 220, 0), (230, 0, 230)


def strip(pos: int, colour) -> np.ndarray:
    """The line as a picture: grey cells, ``pos`` in ``colour``."""
    img = np.full((CELL, CELL * (GOAL + 1), 3), 40, np.uint8)
    img[:, CELL * pos : CELL * (pos + 1)] = colour
    return img


class Line(gym.Env):
    """Cells 0..GOAL, RIGHT moves on, DONE ends (a success at GOAL); no render_mode, no frames.
    ``image_obs``: the observation holds the line's picture as ``image``."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, image_obs: bool = False, render_mode: str | None = None):
        self.image_obs, self.render_mode, self.max_steps = image_obs, render_mode, LIMIT
        space = {"pos": spaces.Box(0, GOAL, (1,), np.float32)}
        if image_obs:
            space["image"] = spaces.Box(0, 255, (CELL, CELL * (GOAL + 1), 3), np.uint8)
        self.observation_space = spaces.Dict(space)
        self.action_space = spaces.Discrete(2)
        self.pos = self.t = 0

    def _obs(self):
        obs = {"pos": np.array([self.pos], np.float32)}
        if self.image_obs:
            obs["image"] = strip(self.pos, BLUE)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        if action == DONE:
            return self._obs(), 0.0, True, False, {"success": self.pos == GOAL, "shortest_path_length": GOAL + 1}
        self.pos = min(self.pos + 1, GOAL)
        return self._obs(), 0.0, False, self.t >= LIMIT, {"success": False} if self.t >= LIMIT else {}

    def render(self):
        if self.render_mode == "rgb_array":
            return strip(self.pos, MAGENTA)
        return None  # as MiniGrid does without render_mode="rgb_array"


class MiniGridStyle(gym.Wrapper):
    """A wrapper that draws the line MiniGrid's way, ``get_frame(tile_size=...)``."""

    def get_frame(self, highlight=True, tile_size=32, agent_pov=False):
        return strip(self.env.unwrapped.pos, GREEN).repeat(4, axis=0).repeat(4, axis=1)


class TwoViews(gym.Wrapper):
    """A wrapper giving the egocentric view and the map (as ObjectNav's env does)."""

    def render_egocentric(self, tile_size=None):
        return strip(self.env.unwrapped.pos, YELLOW)

    def render_topdown(self, tile_size=None):
        return strip(self.env.unwrapped.pos, GREEN)


class ImageOnly(gym.ObservationWrapper):
    """The observation is the picture alone (a Box, not a dict)."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = env.observation_space["image"]

    def observation(self, obs):
        return obs["image"]


class Walker(Expert):
    def act(self, env):
        return DONE if env.unwrapped.pos == GOAL else RIGHT


def task(name, make_env):
    return register_task(
        Task(
            name=name,
            make_env=lambda split, seed: gym.wrappers.RecordEpisodeStatistics(make_env()),
            make_expert=Walker,
        )
    )


OBS = task("line-frames-obs", lambda: Line(image_obs=True))
HOOK = task("line-frames-hook", lambda: MiniGridStyle(Line(image_obs=True)))
VIEWS2 = task("line-frames-views", lambda: TwoViews(Line()))
BOX = task("line-frames-box", lambda: ImageOnly(Line(image_obs=True)))
RGB = task("line-frames-rgb", lambda: Line(render_mode="rgb_array"))
NONE = task("line-frames-none", lambda: Line())


def started(t: Task):
    env = t.env("val", 0)
    obs, _ = env.reset(seed=0)
    return env, obs


def test_hooks_are_found_through_wrappers_the_first_wins():
    env, obs = started(HOOK)
    assert find_hook(env, "get_frame") is not None and find_hook(env.unwrapped, "get_frame") is None
    assert frame_source(env, obs).kind == "minigrid"  # before the observation's image
    inner = MiniGridStyle(Line())
    outer = MiniGridStyle(gym.wrappers.RecordEpisodeStatistics(inner))
    assert find_hook(outer, "get_frame").__self__ is outer
    env, obs = started(VIEWS2)
    ego, top = views(env, None, obs)
    assert (ego == strip(0, YELLOW)).all() and (top == strip(0, GREEN)).all()


def test_each_fallback_in_order():
    env, obs = started(RGB)
    assert frame_source(env, obs).kind == "render"
    env, obs = started(OBS)
    source = frame_source(env, obs)
    assert source.kind == "observation" and source.names == ("the observation's image",)
    image = observation_image(obs)
    assert image.shape[0] >= 96 and (image == BLUE).all(axis=-1).any()
    assert observation_image(obs["image"]) is not None and observation_image(obs["pos"]) is None
    assert observation_image({"image": obs["image"].astype(np.float32)}) is None  # not uint8
    env, obs = started(NONE)
    assert frame_source(env, obs) is None
    assert views(env, None, obs)[0] is BLANK  # the human page: a blank tile, not a refusal


def test_a_fallback_warns_once_naming_the_env_and_nothing_to_draw_is_refused():
    env, obs = started(OBS)
    with pytest.warns(FrameWarning, match=r"env Line .*render_mode=None.*drawing the observation's image instead"):
        replay_source(env, obs)
    env, obs = started(RGB)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert replay_source(env, obs).kind == "render"  # real frames: no warning
    env, obs = started(NONE)
    with pytest.raises(Ask4HelpError, match="render_mode='rgb_array'") as e:
        replay_source(env, obs)
    assert "\n" not in str(e.value)


def gif_frames(path) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(io.BytesIO(path.read_bytes()), index=None, extension=".gif")[..., :3]


def has(frames: np.ndarray, colour, tol: int = 40) -> bool:
    return bool((np.abs(frames.astype(int) - np.array(colour)).max(axis=-1) <= tol).any())


AGENT_MODULE = """
import torch
from ask4help.agents.base import AgentStep, FrozenAgent


class AlwaysRight(FrozenAgent):
    num_actions, belief_size = 2, 2

    def __init__(self):
        super().__init__()
        self.bias = torch.nn.Parameter(torch.tensor([30.0, 0.0]))

    def initial_state(self, b):
        return torch.zeros(1, b, 2)

    def step(self, obs, state, episode_start):
        b = next(iter(obs.values())).shape[0]  # a dict observation, or {"obs": ...} for a plain one
        return AgentStep(self.bias.expand(b, 2), state, torch.zeros(b, 2))


def make_agent():
    return AlwaysRight()
"""


@pytest.fixture
def replay(run_cli, tmp_path, monkeypatch):
    """``replay(task, out)``: 2 episodes of M x N (2 agent steps, then the expert) on ``task``."""
    (tmp_path / "linesagent.py").write_text(AGENT_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))

    def run(t: Task, out):
        return run_cli(
            "replay",
            "--task",
            t.name,
            "--agent",
            "linesagent:make_agent",
            "--helper",
            "mn",
            "--m",
            "2",
            "--n",
            "20",
            "--episodes",
            "2",
            "--out",
            str(out),
        )

    return run


@pytest.mark.slow
def test_replays_of_an_env_without_frames_fall_back_to_its_observation(replay, tmp_path):
    code, out, err = replay(OBS, tmp_path / "r")
    assert code == 0, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning: replay: env Line") and "observation's image" in lines[0]
    frames = gif_frames(tmp_path / "r" / "episode_000.gif")
    assert has(frames, BLUE) and not has(frames, BLANK[0, 0], tol=0)  # the observation, never the grey tile
    assert len(frames) == GOAL + 1  # one frame per step: 4 RIGHT and DONE
    assert has(frames[0], (200, 200, 200), tol=0) and has(frames[-1], (220, 20, 20), tol=10)  # agent, then expert
    page = (tmp_path / "r" / "index.html").read_text()
    assert "draws 1 view: the observation&#x27;s image." in page and "map" not in page
    assert json.loads((tmp_path / "r" / "replays.json").read_text())["views"] == ["the observation's image"]


@pytest.mark.slow
def test_a_plain_image_observation_is_drawn_too(replay, tmp_path):
    code, _, err = replay(BOX, tmp_path / "r")
    assert code == 0 and "observation's image" in err, err
    assert has(gif_frames(tmp_path / "r" / "episode_000.gif"), BLUE)


@pytest.mark.slow
def test_replays_use_a_wrappers_minigrid_style_render(replay, tmp_path):
    code, _, err = replay(HOOK, tmp_path / "r")
    assert code == 0, err
    assert "MiniGrid render (get_frame())" in err and err.count("warning:") == 1
    frames = gif_frames(tmp_path / "r" / "episode_001.gif")
    assert has(frames, GREEN) and not has(frames, BLUE)  # the wrapper's frame, not the observation
    assert "draws 1 view: the MiniGrid render (get_frame())." in (tmp_path / "r" / "index.html").read_text()


@pytest.mark.slow
def test_index_names_exactly_the_views_drawn(replay, tmp_path):
    code, _, err = replay(VIEWS2, tmp_path / "two")
    assert code == 0 and "warning" not in err, err
    page = (tmp_path / "two" / "index.html").read_text()
    assert "draws 2 views: the agent&#x27;s egocentric view and the top-down map side by side." in page
    frames = gif_frames(tmp_path / "two" / "episode_000.gif")
    assert has(frames, YELLOW) and has(frames, GREEN)  # both views are in the frame
    code, _, err = replay(RGB, tmp_path / "one")
    assert code == 0 and "warning" not in err, err
    page = (tmp_path / "one" / "index.html").read_text()
    assert "draws 1 view: the env&#x27;s render() (rgb_array)." in page and "map" not in page
    assert has(gif_frames(tmp_path / "one" / "episode_000.gif"), MAGENTA)


@pytest.mark.slow
def test_replays_of_an_env_with_nothing_to_draw_are_refused(replay, tmp_path):
    code, _, err = replay(NONE, tmp_path / "r")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: replay: env Line has no frames"), err
    assert not list((tmp_path / "r").glob("*.gif")) and not (tmp_path / "r" / "index.html").exists()
