"""What the built-in tasks assemble themselves from: one kit instead of three copies.

Each built-in world (``envs/objectnav``, ``envs/rearrangement``, ``envs/objectnav3d``) has the same
parts under the same names: an env class, a batched engine class, ``episodes.load_episodes`` and
``episodes.FIXED_SPLITS``, ``scenes.split_scene_ids`` and (for the navigation worlds)
``categories.category_index``. :func:`world_task` builds a :class:`~ask4help.tasks.Task` from a
world's package name, its config and the task's own parts (expert, agent, defaults). Worlds are
imported when first used, so ``import ask4help`` stays light (MiniWorld needs OpenGL).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, partial
from typing import Any

from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.refs import import_ref
from ask4help.tasks.base import AgentSpec, EngineSpec, ReportSpec, Task


@dataclass(frozen=True)
class World:
    """A built-in world: its package under ``ask4help.envs`` and the names of its classes there."""

    package: str  # e.g. "ask4help.envs.objectnav"
    env_class: str  # in <package>.env
    engine_class: str  # in <package>.batched
    splits: tuple[str, ...]
    every_split_fixed: bool = False  # every split has a fixed (generated) episode list
    categories: bool = True  # episodes have a target category (--category)
    engine_takes_split: bool = True  # the engine's constructor takes split= beside a schedule

    def part(self, ref: str) -> Any:
        return import_ref(f"{self.package}.{ref}", "built-in world")


@cache
def _episodes(world: World, cfg: Any, split: str) -> tuple | None:
    episodes = world.part("episodes:load_episodes")
    if not world.every_split_fixed and split not in world.part("episodes:FIXED_SPLITS"):
        return None  # train splits: episodes drawn by seed
    return tuple(episodes(split, cfg))


def _filter(world: World, cfg: Any) -> Callable[..., list]:
    def filter_episodes(episodes, split, scene=None, category=None):
        if category is not None and not world.categories:
            raise Ask4HelpError("--category is for ObjectNav; rearrangement episodes have no target category")
        if scene is not None:
            scenes = world.part("scenes:split_scene_ids")(split, cfg.splits)
            if scene not in scenes:
                raise UnknownChoiceError(f"{split} scene id", scene, scenes)
            episodes = [e for e in episodes if e.scene_id == scene]
        if category is not None:
            c = world.part("categories:category_index")(category)
            episodes = [e for e in episodes if e.category == c]
            if not episodes:
                raise Ask4HelpError(f"no {split} episode has target category {category!r}")
        return episodes

    return filter_episodes


def _make_env(world: World, cfg: Any) -> Callable:
    def make_env(split, seed=None):
        return world.part(f"env:{world.env_class}")(split=split, config=cfg)

    return make_env


def _make_engine(world: World, cfg: Any) -> Callable:
    def make_batched_engine(split, num_envs, schedule=None):
        engine = world.part(f"batched:{world.engine_class}")
        if schedule is None:
            return engine.drawn(split, num_envs, cfg)
        return engine(schedule, cfg, split=split) if world.engine_takes_split else engine(schedule, cfg)

    return make_batched_engine


def world_task(
    name: str,
    world: World,
    cfg: Any,
    *,
    make_expert: Callable,
    agent: AgentSpec,
    report: ReportSpec,
    engine_plays_seeds: bool = False,
    engine_warm: Callable | None = None,
    **task_fields,
) -> Task:
    """The built-in task ``name`` on ``world`` with world config ``cfg``: env, episodes, filters and
    batched engine from the world; the expert, agent, report and any other :class:`Task` field given."""
    return Task(
        name=name,
        make_env=_make_env(world, cfg),
        make_expert=make_expert,
        splits=world.splits,
        fixed_episodes=lambda split: _episodes(world, cfg, split),  # cached; Task.episodes copies
        fixed_splits=world.splits if world.every_split_fixed else None,  # known before a list is generated
        filter_episodes=_filter(world, cfg),
        config=cfg,
        agent=agent,
        engine=EngineSpec(
            make=_make_engine(world, cfg),
            plays_seeds=engine_plays_seeds,
            deals=True,
            warm=None if engine_warm is None else partial(engine_warm, cfg=cfg),
        ),
        report=report,
        **task_fields,
    )


def shipped_for(name: str) -> dict[str, str]:
    """The names the built-in task ``name`` ships its checkpoints under (a missing file means none)."""
    return {"agent": f"agent_{name}.safetensors", "policy": f"ask4help_{name}.safetensors"}


def lazy(ref: str) -> Callable[..., Any]:
    """A function that imports ``module:attribute`` on its first call and calls it."""

    def call(*args, **kwargs):
        return import_ref(ref, "built-in part")(*args, **kwargs)

    return call


__all__ = ["World", "lazy", "shipped_for", "world_task"]
