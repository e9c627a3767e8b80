"""Episode metrics and their aggregation (means over episodes, std across repeats)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np


def spl(success: bool, shortest_path_length: int, path_length: int) -> float:
    """Success weighted by path length: S * L* / max(L, L*), with lengths counted in actions."""
    if not success:
        return 0.0
    if shortest_path_length <= 0:
        raise ValueError("shortest_path_length must be positive (End counts as an action)")
    return float(shortest_path_length / max(path_length, shortest_path_length))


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
