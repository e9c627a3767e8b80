"""Task names the CLI accepts, and how to build their envs and configs."""

from __future__ import annotations

from dataclasses import replace

from ask4help.config import ObjectNavConfig, SceneConfig
from ask4help.errors import UnknownChoiceError

TASKS = ("objectnav", "objectnav-tiny")


def tiny_objectnav_config() -> ObjectNavConfig:
    """One 4x4 room, one target object, 30 steps: PPO learns it in about a minute."""
    base = ObjectNavConfig()
    scene = SceneConfig(size=6, max_rooms=1, furniture_per_room=(0, 0), categories_per_scene=1)
    return replace(base, scene=scene, max_steps=30, splits=replace(base.splits, min_start_distance=1))


def task_config(task: str) -> ObjectNavConfig:
    if task == "objectnav":
        return ObjectNavConfig()
    if task == "objectnav-tiny":
        return tiny_objectnav_config()
    raise UnknownChoiceError("task", task, TASKS)


def make_task_env(task: str, split: str, **kwargs):
    from ask4help.envs.objectnav.env import ObjectNavEnv

    return ObjectNavEnv(split=split, config=task_config(task), **kwargs)
