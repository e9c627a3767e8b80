"""Rearrangement (MiniGrid rooms, the paper's RoomR): ``rearrangement`` and ``rearrangement-tiny``.

* World: ``envs/rearrangement`` (one room per scene; fixed val/test episode lists, train splits
  drawn by seed), the ``--scene`` filter, and the task's own metrics ``fixed_strict``,
  ``misplaced`` and ``energy``.
* Expert: the heuristic planner (``envs/rearrangement/expert.py``).
* Agent: ``agents/rearrangement_agent.py``.
* Engine: ``envs/rearrangement/batched.py``; it also plays reset seeds, so evaluation and
  calibration on the drawn train-ask split run on it too.
* Reward: the graded default. The paper's RoomR recipe (``--reward-configs roomr``, its dense energy
  term at weight 1) made the policy ask on most steps (see the rearrangement findings page).
"""

from __future__ import annotations

from ask4help.config import AgentConfig, RearrangementConfig
from ask4help.envs.splits import SPLITS
from ask4help.tasks.base import AgentSpec, ReportSpec, Task
from ask4help.tasks.kit import World, lazy, shipped_for, world_task

WORLD = World(
    "ask4help.envs.rearrangement",
    env_class="RearrangementEnv",
    engine_class="BatchedRearrangement",
    splits=SPLITS,
    categories=False,
)
METRIC_KEYS = ("fixed_strict", "misplaced", "energy")


def rearrangement_task(name: str, cfg: RearrangementConfig) -> Task:
    agent = AgentSpec(build=lazy("ask4help.agents.rearrangement_agent:build_rearrangement_agent"), config=AgentConfig)
    # success and FS against help, like the paper's RoomR figure; its episodes and oracle cost ~4x
    # ObjectNav's, so the demo sweeps 30 of them
    report = ReportSpec(plot_metrics=("fixed_strict",), demo_episodes=30, shipped=shipped_for(name))
    return world_task(
        name,
        WORLD,
        cfg,
        make_expert=lazy("ask4help.envs.rearrangement.expert:RearrangementExpert"),
        agent=agent,
        report=report,
        engine_plays_seeds=True,
        metric_keys=METRIC_KEYS,
        noise_actions=(0, 1, 2, 3, 4, 5),
    )  # every action but Done


REARRANGEMENT = rearrangement_task("rearrangement", RearrangementConfig())
REARRANGEMENT_TINY = rearrangement_task("rearrangement-tiny", RearrangementConfig.tiny())

__all__ = ["METRIC_KEYS", "REARRANGEMENT", "REARRANGEMENT_TINY", "WORLD", "rearrangement_task"]
