"""The worlds (envs only: their tasks are assembled in ``ask4help.tasks``), registered as gymnasium ids
on import.

* ``ask4help/ObjectNav-v0``: multi-room houses (kwargs ``split``, ``config``, ``episodes``,
  ``render_mode``).
* ``ask4help/ObjectNav-Tiny-v0``: one small room (``ObjectNavConfig.tiny()``); for quick learning checks.
"""

import gymnasium as gym

from ask4help.config import ObjectNavConfig

for _id, _kwargs in (
    ("ask4help/ObjectNav-v0", {}),
    ("ask4help/ObjectNav-Tiny-v0", {"config": ObjectNavConfig.tiny()}),
):
    if _id not in gym.registry:
        gym.register(_id, entry_point="ask4help.envs.objectnav.env:ObjectNavEnv", kwargs=_kwargs)
