"""Task names the CLI accepts, and how to build their envs and configs."""

from __future__ import annotations

from dataclasses import replace

from ask4help.config import ObjectNavConfig, SceneConfig
from ask4help.errors import UnknownChoiceError

TASKS = ("objectnav", "objectnav-tiny")


def tiny_objectnav_config() -> ObjectNavConfig:
    """One 5x5 room, two object categories, 50 steps: PPO solves it in about a minute."""
    base = ObjectNavConfig()
    scene = SceneConfig(size=7, max_rooms=1, furniture_per_room=(0, 0), categories_per_scene=2)
    return replace(base, scene=scene, max_steps=50, splits=replace(base.splits, min_start_distance=2))


def task_config(task: str) -> ObjectNavConfig:
    if task == "objectnav":
        return ObjectNavConfig()
    if task == "objectnav-tiny":
        return tiny_objectnav_config()
    raise UnknownChoiceError("task", task, TASKS)


def make_task_env(task: str, split: str, **kwargs):
    from ask4help.envs.objectnav.env import ObjectNavEnv

    return ObjectNavEnv(split=split, config=task_config(task), **kwargs)
