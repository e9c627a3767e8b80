"""How often deployment by target misses, over resampled calibration sets.

``--target-success S --confidence C`` promises: if the calibration episodes are a fair sample of
the deployment episodes, the chosen configuration's success is below S with probability at most
``1 - C`` over the draw of the calibration set. One calibration set gives one draw; this module
draws many, from the per-episode outcomes the calibration stores (bootstrap resamples of its
size, with replacement), selects a configuration on each exactly as ``--target-success`` does,
and counts how often the chosen configuration's success is below S:

- on the calibration pool itself (its per-configuration rate over all calibration episodes: the
  promise as stated, for the calibration's scenes), and
- on a measured split (each configuration's success there, e.g. from a sweep on val or test: the
  promise carried over to unseen scenes, which the bound does not cover).

With ``selection="held-out"`` (:mod:`ask4help.evaluation.calibration`) each resample is split into
its halves as a calibration file is, and the held-out walk picks.

A resample where no configuration's bound clears S abstains (the user would be told so); it is not
a miss. Bootstrap draws from the pool's empirical distribution, so the pool rate plays the true
rate; with few calibration episodes that makes the check approximate.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.bounds import success_lower_bound

RESAMPLES = 1000


def has_outcomes(calibration: Mapping) -> bool:
    return all("outcomes" in r and "proportions" in r for r in calibration["configs"])


def target_misses(
    calibration: Mapping,
    target: float,
    confidence: float = 0.9,
    measured: Mapping | None = None,
    resamples: int = RESAMPLES,
    seed: int = 0,
    thresholds: bool = False,
    selection: str = "auto",
) -> dict:
    """Over ``resamples`` bootstrap calibration sets: how often ``--target-success target`` abstains, and
    how often the operating point it picks has success below ``target`` on the pool and on ``measured``
    (success by operating-point label, :mod:`ask4help.evaluation.operating_points`); ``thresholds``:
    the selection picks among every calibrated point, as ``select_for_success(thresholds=True)``;
    ``selection``: ``bound`` or ``held-out``, as ``select_for_success`` (``auto``: held-out with ``thresholds``)."""
    from ask4help.evaluation.operating_points import row_label, sort_key
    from ask4help.evaluation.selection import fixed_sequence, frontier_order, resolve_selection

    if not has_outcomes(calibration):
        raise Ask4HelpError(
            "the target check needs a calibration with per-episode outcomes; recalibrate with ask4help calibrate"
        )
    rows = [r for r in calibration["configs"] if thresholds or "ask_threshold" not in r]
    labels = [row_label(r) for r in rows]
    order = sorted(range(len(rows)), key=lambda k: sort_key(labels[k]))
    rank = np.empty(len(rows), dtype=np.int64)
    rank[order] = np.arange(len(rows))  # the selection's tie-break: the lower configuration, sampled first
    wins = np.array([[c == "1" for c in r["outcomes"]] for r in rows], dtype=np.int64)  # (configs, n)
    props = np.array([r["proportions"] for r in rows], dtype=np.float64)
    n = wins.shape[1]
    if n == 0 or props.shape != wins.shape:
        raise Ask4HelpError("the calibration's per-episode outcomes and proportions do not match")
    held_out = resolve_selection(selection, thresholds) == "held-out"
    if held_out and n < 2:
        raise Ask4HelpError(f"the held-out selection needs at least 2 calibration episodes, got {n}")
    bound = np.array(
        [success_lower_bound(k, n // 2 if held_out else n, confidence) for k in range((n // 2 if held_out else n) + 1)]
    )  # by success count
    keys = [sort_key(x) for x in labels]
    pool = wins.mean(axis=1)
    rng = np.random.default_rng(seed)
    chosen = []
    for _ in range(resamples):
        idx = rng.integers(0, n, n)
        if held_out:  # the halves of the resample, as held_out_halves splits a calibration
            first, second = idx[0::2], idx[1::2]
            front = frontier_order(wins[:, first].mean(axis=1), props[:, first].mean(axis=1), keys)
            count = wins[:, second].sum(axis=1)
            pick = fixed_sequence(front[::-1], lambda k, count=count: bound[count[k]] >= target)
            chosen.append(-1 if pick is None else pick)
            continue
        ok = bound[wins[:, idx].sum(axis=1)] >= target
        if not ok.any():
            chosen.append(-1)
            continue
        help_ = np.where(ok, props[:, idx].mean(axis=1), np.inf)
        chosen.append(int(np.lexsort((rank, help_))[0]))  # least help, then the lower configuration
    picked = np.array([c for c in chosen if c >= 0], dtype=np.int64)
    out = {
        "target": target,
        "confidence": confidence,
        "resamples": resamples,
        "episodes": n,
        "allowed": 1.0 - confidence,
        "abstained": float(np.mean(np.array(chosen) < 0)),
        "selection": "held-out" if held_out else "bound",
    }
    out["missed_on_pool"] = float(np.mean(pool[picked] < target)) if len(picked) else float("nan")
    if measured is not None and len(picked):
        known = [i for i in picked if labels[i] in measured]
        out["measured_configs"] = len({labels[i] for i in known})
        out["missed_on_split"] = (
            float(np.mean([measured[labels[i]] < target for i in known]))
            if len(known) == len(picked)
            else float("nan")
        )
    return out


__all__ = ["RESAMPLES", "has_outcomes", "target_misses"]
