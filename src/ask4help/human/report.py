"""The paper's human row from a trials DB: EP (expert proportion), SR (success rate), SPL and EL
(episode length) per participant and overall, the algorithmic expert on the same episodes (same
episode, reward configuration and seed, recorded when each trial started) beside them, and the
median response time per help request.

Only complete trials count (an aborted one has no outcome); "overall" pools every complete
trial, as the paper's 131 episodes of 11 participants are pooled. Means are over episodes, as in
``ask4help evaluate``.

The drift check (``drift``): per deployed configuration, the participants' complete trials in the
order they started, against what the policy's calibration promised for it (as ``evaluate`` checks
its episodes, :mod:`ask4help.evaluation.drift`): success at least ``--target-success S`` (else the
configuration's calibrated lower bound, which is at least the S it was picked for) and help at most
the study's ``--max-help`` (else the calibrated upper bound). The sequences need only that no
trial's expected success (help) is below (above) the promise given the trials before it, so
participants may differ.
"""

from __future__ import annotations

import math
import statistics

from ask4help.evaluation.drift import ALARM_LEVEL, describe_drift, drift_report
from ask4help.human.db import TrialDB

KEYS = (("EP", "expert_proportion"), ("SR", "success"), ("SPL", "spl"), ("EL", "episode_length"))


def _mean(values) -> float:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(sum(values) / len(values)) if values else math.nan


def _row(trials: list[dict], response_s: list[float], aborted: int) -> dict:
    human = {short: _mean(t["metrics"].get(key) for t in trials) for short, key in KEYS}
    expert = {short: _mean((t["expert_metrics"] or {}).get(key) for t in trials) for short, key in KEYS}
    return {
        "episodes": len(trials),
        "aborted": aborted,
        "human": human,
        "algorithmic_expert": expert,
        "help_requests": len(response_s),
        "median_response_s": float(statistics.median(response_s)) if response_s else math.nan,
    }


def trials_drift(
    trials: list[dict],
    target_success: float | None = None,
    confidence: float | None = None,
    alpha: float = ALARM_LEVEL,
) -> list[dict]:
    """Per deployed configuration of the complete ``trials`` (task, policy, reward configuration,
    the study's --max-help), the drift report of its trials in the order they started, against the
    policy's calibration (module docstring); ``note`` instead where the policy has no calibration."""
    from ask4help.evaluation.calibration import load_calibration
    from ask4help.evaluation.deploy import calibrated_promise
    from ask4help.shipped import resolve_recorded

    groups: dict[tuple, list[dict]] = {}
    for t in sorted((t for t in trials if t["status"] == "complete"), key=lambda t: t["id"]):
        groups.setdefault((t["task"], t["policy"], t["reward_config"], t["max_help"]), []).append(t)
    out = []
    for (task, policy, reward_config, max_help), mine in groups.items():
        entry = {"task": task, "policy": policy, "reward_config": reward_config, "max_help": max_help}
        calibration = load_calibration(resolve_recorded(policy)) if policy else None
        if calibration is None:
            out.append({**entry, "note": f"no calibration beside the policy {policy}: nothing promised to check"})
            continue
        promise = calibrated_promise(calibration, int(reward_config), max_help, target_success, confidence)
        success = [float(t["success"]) for t in mine]
        help_ = [float(t["expert_proportion"]) for t in mine]
        out.append({**entry, "drift": drift_report(success, help_, promise, alpha)})
    return out


def human_report(
    db: TrialDB, target_success: float | None = None, confidence: float | None = None, alpha: float = ALARM_LEVEL
) -> dict:
    """``{"participants": {id: row}, "overall": row, "configurations": [...], "drift": [...]}``
    (``drift``: :func:`trials_drift` with ``target_success``, ``confidence`` and ``alpha``)."""
    trials = db.trials()
    complete = [t for t in trials if t["status"] == "complete"]
    by_trial: dict[int, list[float]] = {}
    for s in db.steps():
        if s["who"] == "expert" and s["response_s"] is not None:
            by_trial.setdefault(s["trial"], []).append(float(s["response_s"]))
    people = sorted({t["participant"] for t in trials})
    rows = {}
    for p in people:
        mine = [t for t in complete if t["participant"] == p]
        aborted = sum(1 for t in trials if t["participant"] == p and t["status"] == "aborted")
        rows[p] = _row(mine, [r for t in mine for r in by_trial.get(t["id"], [])], aborted)
    overall = _row(
        complete,
        [r for t in complete for r in by_trial.get(t["id"], [])],
        sum(1 for t in trials if t["status"] == "aborted"),
    )
    configs = sorted({(t["task"], t["split"], t["reward_config"], t["policy"], t["agent"]) for t in trials})
    return {
        "participants": rows,
        "overall": overall,
        "configurations": [dict(zip(("task", "split", "reward_config", "policy", "agent"), c)) for c in configs],
        "drift": trials_drift(trials, target_success, confidence, alpha),
    }


def render_table(report: dict) -> str:
    """The report as a fixed-width text table."""
    head = (
        f"{'participant':<16}{'episodes':>9}{'aborted':>8}  {'EP':>6}{'SR':>7}{'SPL':>7}{'EL':>7}   "
        f"{'expert EP':>9}{'SR':>7}{'SPL':>7}{'EL':>7}  {'median RT s':>11}"
    )
    lines = [head, "-" * len(head)]

    def fmt(v, w=7, d=3):
        return f"{'n/a':>{w}}" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:>{w}.{d}f}"

    def line(name, r):
        h, e = r["human"], r["algorithmic_expert"]
        return (
            f"{name:<16}{r['episodes']:>9}{r['aborted']:>8}  {fmt(h['EP'], 6)}{fmt(h['SR'])}{fmt(h['SPL'])}"
            f"{fmt(h['EL'], 7, 1)}   {fmt(e['EP'], 9)}{fmt(e['SR'])}{fmt(e['SPL'])}{fmt(e['EL'], 7, 1)}  "
            f"{fmt(r['median_response_s'], 11, 2)}"
        )

    for p, r in report["participants"].items():
        lines.append(line(p, r))
    lines.append("-" * len(head))
    lines.append(line("overall", report["overall"]))
    for c in report["configurations"]:
        lines.append(
            f"task {c['task']} / {c['split']}, reward configuration {c['reward_config']}, "
            f"policy {c['policy']}, agent {c['agent']}"
        )
    for d in report.get("drift", []):
        where = f"configuration {d['reward_config']} of {d['policy']}"
        lines.append(f"{where}: {d['note']}" if "note" in d else f"{where}: {describe_drift(d['drift'])}")
    lines.append(
        "EP expert proportion, SR success rate, EL episode length (means over complete episodes); "
        "expert: the algorithmic expert on the same episodes and seeds; RT: response time per help request."
    )
    return "\n".join(lines)


__all__ = ["human_report", "render_table", "trials_drift"]
