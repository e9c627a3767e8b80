"""A recorded trial's replay, from the DB alone: the episode is started again as the help loop
started it (``env.reset(seed=trial seed, **the split's reset of the episode)``) and the recorded
actions are executed in order, each frame framed by who acted. Exact for tasks whose env is
deterministic given its reset seed and the actions (ObjectNav is); made in memory, never on disk.
"""

from __future__ import annotations

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.replay import frame_of, gif_bytes
from ask4help.tasks import Task


def trial_episode(task: Task, trial: dict):
    """The episode a trial played, from its ``episode_ref``."""
    ref = trial["episode_ref"] or {}
    if "list_index" in ref:
        return task.episodes(trial["split"])[int(ref["list_index"])]
    if "seed" in ref:
        return int(ref["seed"])
    raise Ask4HelpError(f"trial {trial['id']}: no episode reference")


def trial_frames(task: Task, trial: dict, steps: list[dict]) -> list:
    if trial["task"] != task.name:
        raise Ask4HelpError(f"trial {trial['id']} is of task {trial['task']!r}, the server runs {task.name!r}")
    env = task.env(trial["split"], 0)
    try:
        env.reset(seed=int(trial["seed"]), **task.episode_resetter(trial["split"])(trial_episode(task, trial)))
        frames = []
        for s in steps:
            frames.append(frame_of(env, s["who"] == "expert"))
            env.step(int(s["action"]))
        if not frames:
            frames.append(frame_of(env, False))
        return frames
    finally:
        env.close()


def trial_gif(task: Task, trial: dict, steps: list[dict]) -> bytes:
    return gif_bytes(trial_frames(task, trial, steps))


__all__ = ["trial_episode", "trial_frames", "trial_gif"]
