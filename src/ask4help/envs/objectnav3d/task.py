"""3D ObjectNav and 3D ObjectNav-tiny as registered :class:`ask4help.Task` objects.

Everything task-specific that commands need lives here: the env, the pose-graph expert, the fixed
episodes (the versioned val/test lists; train splits are drawn by seed), the ``--scene`` /
``--category`` filters, the built-in agent (a CNN over the RGB frame, ``agents/objectnav3d_agent.py``)
and the batched engine (``envs/objectnav3d/batched.py``) that training and evaluation run on by default.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

from ask4help.config import (OBJECTNAV3D_DAGGER, AgentConfig, AskRewardConfig, DAggerConfig, House3DConfig,
                             ObjectNav3DConfig, SplitConfig)
from ask4help.envs.splits import SPLITS
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.tasks import Task

TASKS = ("objectnav3d", "objectnav3d-tiny")


def tiny_config() -> ObjectNav3DConfig:
    """One empty 3 m x 3 m room with one target object, 40 steps, a few scenes: for tests and quick
    learning checks."""
    base = ObjectNav3DConfig()
    house = House3DConfig(width=6, depth=6, min_room=6, max_rooms=1, furniture_per_room=(0, 0),
                          categories_per_scene=1)
    splits = SplitConfig(n_train=8, n_val=2, n_test=2, n_calib=2, episodes_per_scene=5, episode_seed=13, min_start_distance=2)
    return replace(base, house=house, splits=splits, max_steps=40)


def task_config(name: str) -> ObjectNav3DConfig:
    if name == "objectnav3d":
        return ObjectNav3DConfig()
    if name == "objectnav3d-tiny":
        return tiny_config()
    raise UnknownChoiceError("task", name, TASKS)


def dagger_config(name: str) -> DAggerConfig:
    """The task's ``train-agent --algo dagger`` defaults (``config.OBJECTNAV3D_DAGGER``). The tiny task's
    run is short enough for a test (``tests/test_objectnav3d_agent.py``): 16,384 env steps on 8 envs
    (twice the gradient steps per frame of 16), beta 1 -> 0 over the first 4,096, lr 3e-3 (at 1e-3 one
    seed in five was still at the start's plateau after 16k steps: README)."""
    if name == "objectnav3d-tiny":
        return replace(OBJECTNAV3D_DAGGER, total_steps=16_384, num_envs=8, teacher_forcing_steps=4_096, lr=3e-3,
                       checkpoint_every=0)
    return OBJECTNAV3D_DAGGER


@lru_cache(maxsize=None)
def _episodes(name: str, split: str) -> tuple | None:
    from ask4help.envs.objectnav3d.episodes import FIXED_SPLITS, load_episodes

    if split not in FIXED_SPLITS:
        return None  # train splits: episodes drawn by seed
    return tuple(load_episodes(split, task_config(name)))


def _filter(name: str):
    def filter_episodes(episodes, split, scene=None, category=None):
        from ask4help.envs.objectnav3d.categories import category_index
        from ask4help.envs.objectnav3d.scenes import split_scene_ids

        if scene is not None:
            scenes = split_scene_ids(split, task_config(name).splits)
            if scene not in scenes:
                raise UnknownChoiceError(f"{split} scene id", scene, scenes)
            episodes = [e for e in episodes if e.scene_id == scene]
        if category is not None:
            c = category_index(category)
            episodes = [e for e in episodes if e.category == c]
            if not episodes:
                raise Ask4HelpError(f"no {split} episode has target category {category!r}")
        return episodes

    return filter_episodes


def _make_env(name: str):
    def make_env(split, seed=None):
        from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

        return ObjectNav3DEnv(split=split, config=task_config(name))

    return make_env


def _batched_engine(name: str):
    def make_batched_engine(split, num_envs, schedule=None):
        from ask4help.envs.objectnav3d.batched import BatchedObjectNav3D

        if schedule is not None:  # fixed episodes, or reset seeds of a train split
            return BatchedObjectNav3D(schedule, task_config(name), split=split)
        return BatchedObjectNav3D.drawn(split, num_envs, task_config(name))

    return make_batched_engine


def _expert():
    from ask4help.experts.objectnav3d import PoseGraphExpert

    return PoseGraphExpert()


def _search_teacher():
    from ask4help.experts.objectnav3d_search import SearchTeacher

    return SearchTeacher()


def _build_agent(env, cfg: AgentConfig = AgentConfig()):
    from ask4help.agents.objectnav3d_agent import build_objectnav3d_agent

    return build_objectnav3d_agent(env, cfg)


def objectnav3d_task(name: str) -> Task:
    task_config(name)  # validates the name
    return Task(
        name=name,
        make_env=_make_env(name),
        make_expert=_expert,
        splits=tuple(SPLITS),
        fixed_episodes=lambda split: _episodes(name, split),
        filter_episodes=_filter(name),
        build_agent=_build_agent,
        agent_config=AgentConfig,
        demo_episodes=30,  # every step renders a frame: 30 episodes take 6 of `make demo`'s 8.5 minutes
        # shipped for `objectnav3d` (none for -tiny: a missing file means none)
        shipped={"agent": f"agent_{name}.safetensors", "policy": f"ask4help_{name}.safetensors"},
        config=task_config(name),
        noise_actions=(0, 1, 2),  # every action but End
        dagger=dagger_config(name),
        teachers={"search": _search_teacher},
        # envs/objectnav3d/batched.py: frames rendered once per pose, then looked up; it also plays
        # reset seeds, so evaluation and calibration on the drawn train splits run on it too
        make_batched_engine=_batched_engine(name),
        engine_plays_seeds=True,
        # help charged per expert step (AskRewardConfig.per_step), the shipped policy's recipe since
        # 2026-12-18 (README, "Ask4Help on the 3D agent"); the tiny task keeps the graded one its test
        # was measured with
        ask_rewards=AskRewardConfig.per_step if name == "objectnav3d" else None,
    )


OBJECTNAV3D = objectnav3d_task("objectnav3d")
OBJECTNAV3D_TINY = objectnav3d_task("objectnav3d-tiny")

__all__ = ["OBJECTNAV3D", "OBJECTNAV3D_TINY", "TASKS", "objectnav3d_task", "task_config", "tiny_config"]
