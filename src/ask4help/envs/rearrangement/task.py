"""Rearrangement and Rearrangement-tiny as registered :class:`ask4help.Task` objects.

Everything task-specific that commands need lives here: the env, the heuristic expert, the fixed
episodes (the versioned val/test lists; train splits are drawn by seed), the ``--scene`` filter,
the built-in agent, the shipped checkpoints, the task's metrics (``fixed_strict``, ``misplaced``, ``energy``)
and the batched engine (``envs/rearrangement/batched.py``) that ``ask4help train`` runs on by default.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

from ask4help.config import AgentConfig, RearrangementConfig, RoomConfig
from ask4help.envs.rearrangement.scenes import SPLITS
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.tasks import Task

TASKS = ("rearrangement", "rearrangement-tiny")
METRIC_KEYS = ("fixed_strict", "misplaced", "energy")


def tiny_config() -> RearrangementConfig:
    """One empty 4x4 room, two pickupables and one openable, one change per episode, 60 steps:
    for tests and quick learning checks."""
    base = RearrangementConfig()
    return replace(base, room=RoomConfig(size=6, furniture=(0, 0), pickupables=2, openables=1),
                   max_steps=60, max_changed=1)


def task_config(name: str) -> RearrangementConfig:
    if name == "rearrangement":
        return RearrangementConfig()
    if name == "rearrangement-tiny":
        return tiny_config()
    raise UnknownChoiceError("task", name, TASKS)


@lru_cache(maxsize=None)
def _episodes(name: str, split: str) -> tuple | None:
    from ask4help.envs.rearrangement.episodes import FIXED_SPLITS, load_episodes

    if split not in FIXED_SPLITS:
        return None  # train splits: episodes drawn by seed
    return tuple(load_episodes(split, task_config(name)))


def _filter(name: str):
    def filter_episodes(episodes, split, scene=None, category=None):
        from ask4help.envs.rearrangement.scenes import split_scene_ids

        if category is not None:
            raise Ask4HelpError("--category is for ObjectNav; rearrangement episodes have no target category")
        if scene is not None:
            scenes = split_scene_ids(split, task_config(name).splits)
            if scene not in scenes:
                raise UnknownChoiceError(f"{split} scene id", scene, scenes)
            episodes = [e for e in episodes if e.scene_id == scene]
        return episodes

    return filter_episodes


def _make_env(name: str):
    def make_env(split, seed=None):
        from ask4help.envs.rearrangement.env import RearrangementEnv

        return RearrangementEnv(split=split, config=task_config(name))

    return make_env


def _batched_engine(name: str):
    def make_batched_engine(split, num_envs, schedule=None):
        from ask4help.envs.rearrangement.batched import BatchedRearrangement

        if schedule is not None:  # fixed episodes, or reset seeds of a train split
            return BatchedRearrangement(schedule, task_config(name), split=split)
        return BatchedRearrangement.drawn(split, num_envs, task_config(name))

    return make_batched_engine


def _expert():
    from ask4help.experts.rearrangement import RearrangementExpert

    return RearrangementExpert()


def _build_agent(env, cfg: AgentConfig = AgentConfig()):
    from ask4help.agents.rearrangement_agent import build_rearrangement_agent

    return build_rearrangement_agent(env, cfg)


def rearrangement_task(name: str) -> Task:
    task_config(name)  # validates the name
    return Task(
        name=name,
        make_env=_make_env(name),
        make_expert=_expert,
        splits=tuple(SPLITS),
        fixed_episodes=lambda split: _episodes(name, split),
        metric_keys=METRIC_KEYS,
        plot_metrics=("fixed_strict",),  # success and FS against help, like the paper's RoomR figure
        demo_episodes=30,  # its episodes and oracle cost ~4x ObjectNav's: 30 keep the demo in ~3.5 min
        filter_episodes=_filter(name),
        build_agent=_build_agent,
        agent_config=AgentConfig,
        # shipped for `rearrangement` (none for -tiny: a missing file means none)
        shipped={"agent": f"agent_{name}.safetensors", "policy": f"ask4help_{name}.safetensors"},
        config=task_config(name),
        noise_actions=(0, 1, 2, 3, 4, 5),  # every action but Done
        make_batched_engine=_batched_engine(name),  # envs/rearrangement/batched.py: `train` runs on it by default
        engine_plays_seeds=True,  # evaluation and calibrate on the drawn train-ask split run on it too
        # no ask_rewards: the graded default. The paper's RoomR recipe (`--reward-configs roomr`, its
        # dense energy term at weight 1) made the policy ask on 71-88% of steps (README, "Rearrangement")
    )


REARRANGEMENT = rearrangement_task("rearrangement")
REARRANGEMENT_TINY = rearrangement_task("rearrangement-tiny")

__all__ = ["METRIC_KEYS", "REARRANGEMENT", "REARRANGEMENT_TINY", "rearrangement_task",
           "task_config", "tiny_config"]
