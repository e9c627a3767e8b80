"""The 3D ObjectNav task on Farama MiniWorld: procedural houses, the pose graph (collisions, the
success rule, distance fields), episodes, the env and the registered tasks (``objectnav3d``,
``objectnav3d-tiny``)."""
