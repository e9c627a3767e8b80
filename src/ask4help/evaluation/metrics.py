"""Episode metrics and their aggregation (means over episodes, std across repeats), and ROC AUC."""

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


def roc_auc(scores, labels) -> float:
    """ROC AUC by the rank-based Mann-Whitney formula, tied scores given their average rank
    (a tie between a positive and a negative counts one half). NaN when a class is absent."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if s.shape != y.shape:
        raise ValueError(f"roc_auc: {s.size} scores but {y.size} labels")
    if np.isnan(s).any():
        raise ValueError("roc_auc: scores contain NaN")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    _, inverse, counts = np.unique(s, return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)  # 1-based rank of the last member of each tie group
    average_rank = ends - (counts - 1) / 2.0
    ranks = average_rank[inverse]
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))
