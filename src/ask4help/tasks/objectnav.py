"""ObjectNav (MiniGrid houses): the task ``objectnav`` and its tiny variant ``objectnav-tiny``.

* World: ``envs/objectnav`` (procedural multi-room houses; every split has a generated, fixed
  episode list, val/test versioned in ``data/episodes``), ``--scene`` / ``--category`` filters.
* Expert: the shortest-path planner (``experts/shortest_path.py``).
* Agent: ``agents/objectnav_agent.py`` (our EmbCLIP); its target detector gets the MiniGrid
  ``(object type, colour)`` code of each category from here.
* Engine: ``envs/objectnav/batched.py`` (all envs as arrays), which training and evaluation run on.
* Reward: help charged per expert step (``AskRewardConfig.per_step``), the shipped policy's recipe;
  the tiny task, which the learning tests train on, keeps the graded default they were measured with.
"""

from __future__ import annotations

from ask4help.config import AgentConfig, AskRewardConfig, ObjectNavConfig
from ask4help.envs.splits import SPLITS
from ask4help.tasks.base import AgentSpec, ReportSpec, Task
from ask4help.tasks.kit import World, lazy, shipped_for, world_task

WORLD = World(
    "ask4help.envs.objectnav",
    env_class="ObjectNavEnv",
    engine_class="BatchedObjectNav",
    splits=SPLITS,
    every_split_fixed=True,
    engine_takes_split=False,
)


def category_codes() -> list[tuple[int, int]]:
    """MiniGrid's ``(OBJECT_TO_IDX[type], COLOR_TO_IDX[colour])`` of every ObjectNav category, in order."""
    from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

    from ask4help.envs.objectnav.categories import CATEGORIES

    return [(OBJECT_TO_IDX[t], COLOR_TO_IDX[c]) for c, t in (name.split(" ") for name in CATEGORIES)]


def build_agent(env, cfg: AgentConfig = AgentConfig()):
    """The built-in ObjectNav agent for ``env``'s spaces."""
    from ask4help.agents.objectnav_agent import build_objectnav_agent

    return build_objectnav_agent(env, cfg, category_codes())


def _expert():
    from ask4help.experts.shortest_path import ShortestPathExpert

    return ShortestPathExpert()


def objectnav_task(name: str, cfg: ObjectNavConfig, **fields) -> Task:
    return world_task(
        name,
        WORLD,
        cfg,
        make_expert=_expert,
        agent=AgentSpec(build=build_agent, config=AgentConfig),
        report=ReportSpec(shipped=shipped_for(name), demo_engine="cached"),
        noise_actions=(0, 1, 2),  # every action but End (paper Sec. 4.3.3)
        engine_warm=lazy("ask4help.envs.objectnav.batched:warm_split"),  # the scenes' tables once per sweep
        **fields,
    )


OBJECTNAV = objectnav_task("objectnav", ObjectNavConfig(), ask_rewards=AskRewardConfig.per_step)
OBJECTNAV_TINY = objectnav_task("objectnav-tiny", ObjectNavConfig.tiny())

__all__ = ["OBJECTNAV", "OBJECTNAV_TINY", "WORLD", "build_agent", "category_codes", "objectnav_task"]
