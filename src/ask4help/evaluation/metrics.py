"""Episode metrics and their aggregation (means over episodes, std across repeats)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from ask4help.tasks import spl  # noqa: F401  (SPL is part of the task contract; re-exported here)


def aggregate(episodes: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Mean of every metric over episodes, plus ``episodes`` (the count)."""
    rows = list(episodes)
    if not rows:
        return {"episodes": 0}
    keys = rows[0].keys()
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    out["episodes"] = len(rows)
    return out


def aggregate_repeats(repeats: list[dict[str, float]]) -> dict[str, float]:
    """Mean over repeats of each aggregate, with ``<key>_std`` (population std) across repeats."""
    out: dict[str, float] = {}
    for k in repeats[0]:
        if k == "episodes":
            out[k] = int(repeats[0][k])
            continue
        values = np.array([r[k] for r in repeats], dtype=float)
        out[k] = float(values.mean())
        out[f"{k}_std"] = float(values.std())
    return out
