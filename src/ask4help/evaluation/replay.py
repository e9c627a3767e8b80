"""Episode replays anyone can watch: an animated GIF per episode (the env's views side by side, the
expert's steps framed red) and an ``index.html`` to browse them, which names the views drawn.

The views are the first source :mod:`ask4help.evaluation.frames` finds on the first episode's env
(the egocentric view and the map, ``render()`` in ``rgb_array`` mode, a MiniGrid ``get_frame()``,
or the observation's image); a fallback is said once on stderr, and an env with nothing to draw is
refused before any GIF is written.

Why GIF (imageio's Pillow writer): it plays in every browser and in a README with nothing else
installed (MP4 would need ffmpeg). Each frame is the state a step starts from, framed by who takes
that step, with a progress bar below; the last frame is held a little longer.
"""

from __future__ import annotations

import html
import io
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.frames import FrameSource, composed, draw, replay_source, views
from ask4help.evaluation.stepper import EpisodeStepper

TILE = 16  # pixels per grid cell in replays (the page uses the env's own, 32)
FRAME_MS = 250


def with_progress(frames: list[np.ndarray]) -> np.ndarray:
    """The frames with a progress bar below them (step k of n: the first (k + 1) / n dark). It also
    keeps one GIF frame per step: Pillow merges identical consecutive frames (an agent bumping into
    a wall), and the bar differs at every step of episodes up to the frame's width in steps."""
    n = len(frames)
    stack = np.stack(frames)
    h, w = stack.shape[1:3]
    bar = np.full((n, 5, w, 3), 235, dtype=np.uint8)
    for k in range(n):
        bar[k, :, : int(round((k + 1) * w / n))] = 60
    return np.concatenate([stack, bar], axis=1)


def gif_bytes(frames: list[np.ndarray], frame_ms: int = FRAME_MS) -> bytes:
    import imageio.v3 as iio

    if not frames:
        raise ValueError("a replay needs at least one frame")
    # one frame: a scalar duration (Pillow takes a list only for an animation)
    durations = [frame_ms] * (len(frames) - 1) + [frame_ms * 6] if len(frames) > 1 else frame_ms * 6
    buf = io.BytesIO()
    iio.imwrite(buf, with_progress(frames), extension=".gif", duration=durations, loop=0)
    return buf.getvalue()


def frame_of(env, expert: bool, source: FrameSource | None = None, obs=None) -> np.ndarray:
    """One replay frame of ``env``'s current state from ``source`` (None: the first source that has
    one, a blank tile if none), framed by who takes the step."""
    ego, topdown = views(env, TILE, obs) if source is None else draw(source, env, obs, TILE)
    return composed(ego, topdown, expert)


def play_recorded(
    stepper: EpisodeStepper, source: FrameSource | None = None
) -> tuple[list[np.ndarray], list[bool], dict[str, float]]:
    """Step an episode to its end, drawing each step's starting state (from ``source``): ``(frames,
    expert per step, metrics)``. The last frame is the last step's start."""
    frames, who = [], []
    while not stepper.done:
        frames.append(frame_of(stepper.env, stepper.expert_acts, source, stepper.task_obs))
        who.append(stepper.expert_acts)
        stepper.step()
    return frames, who, stepper.metrics


def write_replays(out: Path, episodes: list, make_stepper, title: str, about: dict | None = None) -> list[dict]:
    """Per episode ``k``: ``episode_{k:03d}.gif`` from ``make_stepper(k)``; then ``index.html`` and
    ``replays.json`` (every episode's metrics and the views drawn). Returns the rows of the index."""
    from ask4help.outputs import write_bytes_atomic, write_text_atomic

    out = Path(out)
    rows, source = [], None
    for k, episode in enumerate(episodes):
        stepper = make_stepper(k)
        if source is None:  # chosen (and a fallback said) once, on the first episode's first state
            try:
                source = replay_source(stepper.env, stepper.task_obs)
            except Ask4HelpError:
                stepper.loop.close()
                raise
        frames, who, metrics = play_recorded(stepper, source)
        name = f"episode_{k:03d}.gif"
        write_bytes_atomic(out / name, gif_bytes(frames))
        rows.append(
            {
                "file": name,
                "episode": str(getattr(episode, "episode_id", episode)),
                "expert_steps": [int(w) for w in who],
                **metrics,
            }
        )
    names = list(source.names) if source is not None else []
    write_text_atomic(
        out / "replays.json", json.dumps({**(about or {}), "views": names, "episodes": rows}, indent=1) + "\n"
    )
    write_text_atomic(out / "index.html", index_html(rows, title, names))
    return rows


def index_html(rows: list[dict], title: str, names: list[str] | tuple[str, ...] = ()) -> str:
    """The page of the replays; ``names``: the views each GIF draws, in order (said on the page)."""
    shown = (" and ".join(names) + (" side by side" if len(names) > 1 else "")) if names else "no view"
    count = f"{len(names)} view{'s' if len(names) != 1 else ''}"
    cells = []
    for r in rows:
        spl = "n/a" if r["spl"] != r["spl"] else f"{r['spl']:.2f}"
        caption = (
            f"{html.escape(r['episode'])}: {'success' if r['success'] else 'failure'}, SPL {spl}, "
            f"{int(r['episode_length'])} steps, expert {r['expert_proportion']:.0%}"
        )
        cells.append(
            f"<figure><img src='{html.escape(r['file'])}' alt='{caption}'><figcaption>{caption}</figcaption></figure>"
        )
    return (
        "<!doctype html><meta charset='utf-8'><title>" + html.escape(title) + "</title><style>body{font-family:"
        "sans-serif;margin:1em}figure{display:inline-block;margin:.5em;vertical-align:top}figcaption{font-size:"
        ".85em;max-width:320px}</style><h1>" + html.escape(title) + f"</h1><p class='views'>Each replay draws "
        f"{count}: {html.escape(shown)}. Steps the expert took are framed red, the agent's grey; the last frame "
        "is held.</p>\n" + "\n".join(cells) + "\n"
    )


@dataclass(frozen=True)
class ReplayPlay:
    """Who plays the replayed episodes: the helper (its name, and a fresh one per episode), the
    expert of episode k (``make_expert(seed + k)``), the reward configuration, the help-loop seed of
    the first episode, the agent's file as recorded, and the page's title."""

    helper: str
    make_helper: Callable[[], Any]
    make_expert: Callable[[int], Any]
    reward_config: int
    seed: int
    agent_path: str
    title: str


def write_helper_replays(out: Path, problem, split: str, episodes: list, play: ReplayPlay) -> list[dict]:
    """GIFs of ``episodes`` of ``split`` of ``problem`` (episode k with help-loop seed ``play.seed + k``,
    as ``human serve`` plays them), ``index.html`` and ``replays.json`` in ``out``."""

    def stepper(k):
        seed = play.seed + k
        return EpisodeStepper(
            replace(problem, expert=play.make_expert(seed)),
            play.make_helper(),
            split,
            episodes[k],
            seed,
            play.reward_config,
        )

    about = {
        "task": problem.task.name,
        "split": split,
        "helper": play.helper,
        "agent": play.agent_path,
        "seed": play.seed,
        "reward_config": play.reward_config if play.helper == "ask4help" else None,
    }
    return write_replays(out, episodes, stepper, play.title, about)


DEMO_REPLAYS = 3
DEMO_TARGET = 0.9  # the replays' deployment: --target-success 0.9 (calibrated, confidence 0.9)


def demo_rule(calibration: dict):
    """``(rule, note)``: how the demo's replays deploy a policy with this calibration: at
    ``--target-success 0.9`` (confidence 0.9); where no configuration reaches it (a weak policy, a
    small calibration), at the configuration of the most calibrated success (the least help among
    equals), with the one line ``note`` saying so (else None)."""
    from ask4help.errors import Ask4HelpError
    from ask4help.evaluation.deploy import DeploymentRule
    from ask4help.evaluation.selection import select_for_success

    try:
        select_for_success(calibration, DEMO_TARGET, 0.9)
        return DeploymentRule(target_success=DEMO_TARGET, confidence=0.9), None
    except Ask4HelpError as e:
        rows = [r for r in calibration["configs"] if "ask_threshold" not in r]
        best = max(rows, key=lambda r: (r["success"], -r["expert_proportion"], -r["reward_config"]))
        note = (
            f"the replays: {e}; they play reward configuration {best['reward_config']} instead "
            f"(the most calibrated success, {best['success']:.3f})"
        )
        return DeploymentRule(reward_config=best["reward_config"]), note


def demo_replays(out: Path, task, episodes: int = DEMO_REPLAYS, files=None, rule=None) -> Path:
    """``ask4help demo``'s replays: the task's policy (``files``: a
    :class:`ask4help.help.loading.ModelFiles`; None: the shipped agent and policy) at the
    calibrated configuration for ``--target-success 0.9`` (or as ``rule``, see :func:`demo_rule`)
    on ``episodes`` val episodes spread over the scenes, in ``out``."""
    from ask4help.evaluation.deploy import DeploymentRule, load_ask4help
    from ask4help.evaluation.episodes import study_episodes
    from ask4help.evaluation.helpers import Ask4HelpHelper, make_expert
    from ask4help.help.loading import ModelFiles
    from ask4help.outputs import check_output_dir

    task_obj = task
    check_output_dir(out)
    rule = rule or DeploymentRule(target_success=DEMO_TARGET, confidence=0.9)
    loaded = load_ask4help(task_obj, files or ModelFiles(), rule)
    chosen, _ = study_episodes(task_obj, "val", episodes, 0)
    config = loaded["reward_config"]
    how = f"--target-success {DEMO_TARGET}" if rule.target_success is not None else "the most calibrated success"
    play = ReplayPlay(
        "ask4help",
        lambda: Ask4HelpHelper(loaded["policy"], config),
        lambda s: make_expert("shortest-path", None, s, task_obj),
        config,
        0,
        loaded["agent_path"],
        f"ask4help (reward configuration {config}, {how}) on {task_obj.name}/val",
    )
    write_helper_replays(out, replace(loaded["problem"], success_predictor=None), "val", chosen, play)
    return out / "index.html"


__all__ = [
    "DEMO_REPLAYS",
    "DEMO_TARGET",
    "FRAME_MS",
    "ReplayPlay",
    "TILE",
    "demo_replays",
    "demo_rule",
    "frame_of",
    "gif_bytes",
    "index_html",
    "play_recorded",
    "with_progress",
    "write_helper_replays",
    "write_replays",
]
