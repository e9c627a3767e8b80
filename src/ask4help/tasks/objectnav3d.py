"""3D ObjectNav (MiniWorld houses, rendered headless): ``objectnav3d`` and ``objectnav3d-tiny``.

* World: ``envs/objectnav3d`` (RGB frames; fixed val/test episode lists, train splits drawn by
  seed), ``--scene`` / ``--category`` filters.
* Expert: the pose-graph planner (``experts/objectnav3d.py``); DAgger may also be taught by the
  ``search`` teacher (``envs/objectnav3d/search_expert.py``), which looks for the target first.
* Agent: a CNN over the RGB frame (``agents/objectnav3d_agent.py``), trained with DAgger; its
  defaults are ``config.OBJECTNAV3D_DAGGER`` (a short variant for the tiny task, for tests).
* Engine: ``envs/objectnav3d/batched.py`` (a frame rendered once per pose, then looked up); it also
  plays reset seeds, so evaluation and calibration on drawn splits run on it too.
* Reward: help charged per expert step (``AskRewardConfig.per_step``), the shipped policy's recipe;
  the tiny task keeps the graded default its test was measured with.
"""

from __future__ import annotations

from dataclasses import replace

from ask4help.config import OBJECTNAV3D_DAGGER, AgentConfig, AskRewardConfig, DAggerConfig, ObjectNav3DConfig
from ask4help.envs.splits import SPLITS
from ask4help.tasks.base import AgentSpec, ReportSpec, Task
from ask4help.tasks.kit import World, lazy, shipped_for, world_task

WORLD = World(
    "ask4help.envs.objectnav3d", env_class="ObjectNav3DEnv", engine_class="BatchedObjectNav3D", splits=SPLITS
)

# The tiny task's DAgger run is short enough for a test (tests/test_objectnav3d_agent.py): 16,384 env
# steps on 8 envs, beta 1 -> 0 over the first 4,096, lr 3e-3 (at 1e-3 one seed in five stayed on the
# start's plateau after 16k steps: see the 3D agent's findings page).
TINY_DAGGER: DAggerConfig = replace(
    OBJECTNAV3D_DAGGER, total_steps=16_384, num_envs=8, teacher_forcing_steps=4_096, lr=3e-3, checkpoint_every=0
)


def objectnav3d_task(name: str, cfg: ObjectNav3DConfig, dagger: DAggerConfig, **fields) -> Task:
    agent = AgentSpec(
        build=lazy("ask4help.agents.objectnav3d_agent:build_objectnav3d_agent"),
        config=AgentConfig,
        dagger=dagger,
        teachers={"search": lazy("ask4help.envs.objectnav3d.search_expert:SearchTeacher")},
    )
    # every step renders a frame: the demo sweeps 30 episodes
    report = ReportSpec(demo_episodes=30, shipped=shipped_for(name), demo_engine="cached")
    return world_task(
        name,
        WORLD,
        cfg,
        make_expert=lazy("ask4help.experts.objectnav3d:PoseGraphExpert"),
        agent=agent,
        report=report,
        engine_plays_seeds=True,
        engine_warm=lazy("ask4help.envs.objectnav3d.batched:warm_split"),  # the scenes rendered once per sweep
        noise_actions=(0, 1, 2),  # every action but End
        **fields,
    )


OBJECTNAV3D = objectnav3d_task(
    "objectnav3d", ObjectNav3DConfig(), OBJECTNAV3D_DAGGER, ask_rewards=AskRewardConfig.per_step
)
OBJECTNAV3D_TINY = objectnav3d_task("objectnav3d-tiny", ObjectNav3DConfig.tiny(), TINY_DAGGER)

__all__ = ["OBJECTNAV3D", "OBJECTNAV3D_TINY", "TINY_DAGGER", "WORLD", "objectnav3d_task"]
