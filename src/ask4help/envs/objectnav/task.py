"""ObjectNav and ObjectNav-tiny as registered :class:`ask4help.Task` objects.

Everything task-specific that commands need lives here: the env, the shortest-path expert, the
fixed episodes (the versioned val/test lists; train splits have a deterministic generation), the
``--scene`` / ``--category`` filters, the built-in agent, the shipped checkpoints and the batched
engine (``envs/objectnav/batched.py``) that ``ask4help train`` runs on by default.
"""

from __future__ import annotations

from functools import lru_cache

from ask4help.config import AgentConfig, AskRewardConfig, ObjectNavConfig
from ask4help.envs.objectnav.scenes import SPLITS
from ask4help.envs.registry import task_config
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.tasks import Task


@lru_cache(maxsize=None)
def _episodes(task: str, split: str) -> tuple:
    from ask4help.envs.objectnav.episodes import load_episodes

    return tuple(load_episodes(split, task_config(task)))


def _filter(task: str):
    def filter_episodes(episodes, split, scene=None, category=None):
        from ask4help.envs.objectnav.categories import category_index
        from ask4help.envs.objectnav.scenes import split_scene_ids

        if scene is not None:
            scenes = split_scene_ids(split, task_config(task).splits)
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


def _make_env(task: str):
    def make_env(split, seed=None):
        from ask4help.envs.objectnav.env import ObjectNavEnv

        return ObjectNavEnv(split=split, config=task_config(task))

    return make_env


def _batched_engine(task: str):
    def make_batched_engine(split, num_envs, schedule=None):
        from ask4help.envs.objectnav.batched import BatchedObjectNav

        if schedule is not None:
            return BatchedObjectNav(schedule, task_config(task))
        return BatchedObjectNav.drawn(split, num_envs, task_config(task))

    return make_batched_engine


def _expert():
    from ask4help.experts.shortest_path import ShortestPathExpert

    return ShortestPathExpert()


def _build_agent(env, cfg: AgentConfig = AgentConfig()):
    from ask4help.agents.registry import build_agent

    return build_agent(env, cfg)


def objectnav_task(name: str) -> Task:
    task_config(name)  # validates the name
    return Task(
        name=name,
        make_env=_make_env(name),
        make_expert=_expert,
        splits=tuple(SPLITS),
        fixed_episodes=lambda split: _episodes(name, split),  # cached; Task.episodes copies
        filter_episodes=_filter(name),
        build_agent=_build_agent,
        agent_config=AgentConfig,
        shipped={"agent": f"agent_{name}.safetensors", "policy": f"ask4help_{name}.safetensors"},
        config=task_config(name),
        noise_actions=(0, 1, 2),  # every action but End (paper Sec. 4.3.3)
        make_batched_engine=_batched_engine(name),
        # help charged per expert step (AskRewardConfig.per_step): the shipped policy's recipe. The
        # tiny task, which the learning tests train on, keeps the graded one they were measured with.
        ask_rewards=AskRewardConfig.per_step if name == "objectnav" else None,
    )


OBJECTNAV = objectnav_task("objectnav")
OBJECTNAV_TINY = objectnav_task("objectnav-tiny")

__all__ = ["OBJECTNAV", "OBJECTNAV_TINY", "ObjectNavConfig", "objectnav_task"]
