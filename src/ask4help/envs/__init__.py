"""Embodied tasks, registered as gymnasium ids on import.

* ``ask4help/ObjectNav-v0``: multi-room houses (the default task; kwargs ``split``, ``config``,
  ``episodes``, ``render_mode``).
* ``ask4help/ObjectNav-Tiny-v0``: one small room, two categories; for quick learning checks.
"""

import gymnasium as gym

from ask4help.envs.registry import TASKS, make_task_env, tiny_objectnav_config

__all__ = ["TASKS", "make_task_env", "tiny_objectnav_config"]

for _id, _kwargs in (
    ("ask4help/ObjectNav-v0", {}),
    ("ask4help/ObjectNav-Tiny-v0", {"config": tiny_objectnav_config()}),
):
    if _id not in gym.registry:
        gym.register(_id, entry_point="ask4help.envs.objectnav.env:ObjectNavEnv", kwargs=_kwargs)
