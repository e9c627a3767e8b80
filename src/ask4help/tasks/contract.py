"""The env contract every task keeps, and the per-episode metrics read from it.

What a task's env must give (everything else has a default):

==========================  =========================================================================
``info`` key (last step)    meaning, and the default when the env does not give it
==========================  =========================================================================
``success`` (required)      bool: the episode succeeded. (Or ``info["episode_metrics"]["success"]``.)
``spl``                     success weighted by path length; default: from ``shortest_path_length``
                            when the env gives it (``S * L* / max(L, L*)``), else NaN (shown n/a)
``shortest_path_length``    L*, optimal number of actions from the start (End included)
``dist_to_target``          remaining distance to the goal at the end; default NaN
``episode_metrics``         a dict with any of the above (ObjectNav gives all of them here)
==========================  =========================================================================

``episode_length`` is counted by the help loop. A task's own extra metrics (``Task.metric_keys``)
are read from the same places. ``get_state()`` / ``set_state()`` on the env (through wrappers) are
optional: without them training still writes its checkpoints and model, and ``--resume`` says
that the continuation is not exact.

Episodes: a task with fixed evaluation episodes returns them from ``fixed_episodes(split)`` and
starts one with ``env.reset(**episode_reset(episode))`` (default: ``options={"episode": e}``).
Without fixed lists, an episode is a reset seed drawn from the split by the evaluation seed, so
the same seed gives the same episodes whatever the number of envs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ask4help.envs.metrics import spl
from ask4help.errors import Ask4HelpError


def episode_metrics(info: dict, length: int, extra_keys: Sequence[str] = (), failed: bool = False) -> dict[str, float]:
    """The per-episode task metrics from the last step's ``info`` (see ``ask4help.tasks`` for the
    contract): ``success`` is required; SPL, distance to target and the task's own metrics are
    read where given (SPL also from ``shortest_path_length``), NaN otherwise."""
    given = {**info, **(info.get("episode_metrics") or {})}
    if "success" not in given and not failed:
        raise Ask4HelpError(
            "the task env ended an episode without info['success'] (see ask4help.tasks: "
            "the last step's info must say whether the episode succeeded)"
        )
    success = 0.0 if failed else float(given["success"])
    if failed:
        value = 0.0
    elif "spl" in given:
        value = float(given["spl"])
    elif "shortest_path_length" in given:
        value = spl(bool(success), int(given["shortest_path_length"]), length)
    else:
        value = math.nan
    out = {
        "success": success,
        "spl": value,
        "episode_length": float(given.get("episode_length", length)),
        "dist_to_target": float(given.get("dist_to_target", math.nan)),
    }
    for k in extra_keys:
        out[k] = float(given.get(k, math.nan))
    return out


__all__ = ["episode_metrics", "spl"]
