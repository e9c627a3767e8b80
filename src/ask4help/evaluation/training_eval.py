"""A training run's progress against the baselines (``train --eval-every``): what is measured and
how it is summarised; the callback that measures it while training is
:mod:`ask4help.evaluation.eval_callback`.

On a small held-out set of calibration-split episodes (:func:`eval_episodes`, the ones
``calibrate`` spreads over the split, never the train-ask scenes the policy trains on):

- once, at the start (they do not change while the policy trains): Naive Helper over its ``p``
  grid, the M x N heuristic over its grid, the agent alone and the expert alone, and the hindsight
  takeover oracle's frontier (:mod:`ask4help.evaluation.oracle`; a task whose env has no
  ``get_state`` / ``set_state`` has none, and the ratios to it are left out);
- at each evaluation, the current policy at its reward configurations (:func:`policy_rows`).

Each is measured as a sweep point (:func:`ask4help.evaluation.sweep.measure`, one repeat) and
summarised per method (Ask4Help, each baseline family, the oracle) as the help it needs at each
success level: interpolated linearly along the method's success-versus-help frontier
(:func:`ask4help.evaluation.compare.frontier`; the agent alone's point, no help, starts every
frontier but the oracle's, whose first point is the agent alone), None where the method never gets
there (:func:`help_at`).

The run's metric (:func:`score`) is Ask4Help's help at ``metric_level`` success (lower is better);
where the policy does not reach that level it is ``1 +`` how far its best success falls short, so
any policy that reaches it scores better than any that does not, and one that comes closer scores
better than one that does not.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import replace
from functools import partial

from ask4help.config import SweepConfig, TrainingEvalConfig
from ask4help.evaluation import helpers as H
from ask4help.evaluation.compare import baseline_rows, frontier
from ask4help.help.problem import HelpProblem

OURS = "Ask4Help"
ORACLE = "oracle"
BASELINE_FAMILIES = ("Naive Helper", "M x N")  # the curves the summary names; agent / expert alone anchor them
KEPT = ("method", "param", "family", "success", "expert_proportion")


def eval_problem(problem: HelpProblem) -> HelpProblem:
    """The problem an evaluation runs on: on the CPU, with copies of the frozen agent and predictor
    (the help loop moves its agent to its device: the training loop's must stay where it is)."""
    agent = copy.deepcopy(problem.agent).cpu()
    predictor = problem.success_predictor
    if predictor is not None:
        predictor = copy.deepcopy(predictor).cpu()
    return replace(problem, agent=agent, success_predictor=predictor, expert=None, device="cpu")


def eval_episodes(problem: HelpProblem, cfg: TrainingEvalConfig) -> tuple[str, list]:
    """``(split, episodes)``: ``cfg.episodes`` held-out episodes of the task's calibration split."""
    from ask4help.evaluation.calibration import calibration_episodes, calibration_split

    split = calibration_split(problem.task)
    return split, calibration_episodes(problem.task, cfg.episodes, cfg.seed, split)


def _sweep(cfg: TrainingEvalConfig) -> SweepConfig:
    return SweepConfig(repeats=1, seed=cfg.seed, envs=cfg.envs, engine="auto", agent_noise="episode")


def _measure(problem: HelpProblem, policy, episodes: Sequence, split: str, cfg: TrainingEvalConfig, points) -> list:
    from ask4help.evaluation.sweep import SweepInputs, lane_jobs, measure_job

    inputs, sweep = SweepInputs(problem, policy, episodes, split), _sweep(cfg)
    rows = {}
    for job in lane_jobs(list(points), sweep):  # the points as lanes of one loop per kind
        rows.update(zip(map(id, job), measure_job(inputs, sweep, job)))
    return [{"method": pt.method, "param": pt.param, **_sep(rows[id(pt)])} for pt in points]


def chosen_configs(num_configs: int, wanted: int) -> list[int]:
    """``wanted`` of ``num_configs`` reward configurations spread evenly, first and last included
    (0 or at least ``num_configs``: every one)."""
    if wanted <= 0 or wanted >= num_configs:
        return list(range(num_configs))
    if wanted == 1:
        return [num_configs // 2]
    return sorted({round(k * (num_configs - 1) / (wanted - 1)) for k in range(wanted)})


def policy_rows(problem: HelpProblem, policy, episodes: Sequence, split: str, cfg: TrainingEvalConfig) -> list[dict]:
    """Success and help of ``policy`` (a copy: the helper sets its mode) at its chosen reward
    configurations on ``episodes``."""
    from ask4help.evaluation.lanes import AskPoint
    from ask4help.evaluation.sweep import Point

    policy = copy.deepcopy(policy).cpu()
    configs = chosen_configs(len(problem.setup.rewards.fail_costs), cfg.configs)
    points = [
        Point(
            "points", "ask4help", i, partial(H.Ask4HelpHelper, policy, i), reward_config=i, lane=(policy, AskPoint(i))
        )
        for i in configs
    ]
    return [{**r, "family": OURS} for r in _measure(problem, policy, episodes, split, cfg, points)]


def baseline_measurements(problem: HelpProblem, episodes: Sequence, split: str, cfg: TrainingEvalConfig) -> dict:
    """``{"rows": [...], "oracle": [...] | None, "oracle_missing": str | None}``: the baselines'
    points (each with its ``family``) and the oracle's frontier on ``episodes`` (measured once)."""
    from ask4help.evaluation.oracle import OracleUnavailable, oracle_points
    from ask4help.evaluation.sweep import Point

    points = [Point("points", "nh", p, partial(H.NaiveHelper, p)) for p in cfg.nh_p]
    points += [Point("points", "none", None, H.NoHelp), Point("points", "expert", None, H.ExpertOnly)]
    mn = [Point("mn", "mn", f"{m}x{n}", partial(H.HeuristicMN, m, n)) for m in cfg.mn for n in cfg.mn]
    results = {
        "points": _measure(problem, None, episodes, split, cfg, points),
        "mn": _measure(problem, None, episodes, split, cfg, mn),
    }
    rows = [{k: r[k] for k in KEPT} for r in baseline_rows(results)]
    oracle, missing = None, None
    try:
        found = oracle_points(problem, episodes, split, seed=cfg.seed)
        oracle = [{"method": "oracle", "param": r["param"], "family": ORACLE, **_sep(r)} for r in found]
    except OracleUnavailable as e:
        missing = str(e)
    return {"rows": rows, "oracle": oracle, "oracle_missing": missing}


def _sep(row: dict) -> dict:
    return {"success": row["success"], "expert_proportion": row["expert_proportion"]}


def help_at(rows: Sequence[dict], level: float, anchor: dict | None = None) -> float | None:
    """The help (expert proportion) ``rows`` need for ``level`` success, interpolated linearly along
    their frontier (from ``anchor``, the agent alone, where given); None where none reaches it."""
    front = frontier([*rows, *([anchor] if anchor is not None else [])])
    for k, r in enumerate(front):
        if r["success"] >= level - 1e-12:
            if k == 0:
                return float(r["expert_proportion"])
            lo = front[k - 1]
            t = (level - lo["success"]) / (r["success"] - lo["success"])
            return float(lo["expert_proportion"] + t * (r["expert_proportion"] - lo["expert_proportion"]))
    return None


def summarise(ours: Sequence[dict], baselines: dict, cfg: TrainingEvalConfig) -> list[dict]:
    """Per success level of ``cfg.levels``: the help each method needs (None: not reached), the
    best baseline there, and Ask4Help's help over the oracle's (None where either is None or the
    oracle needs none)."""
    rows = baselines["rows"]
    alone = next((r for r in rows if r["family"] == "agent alone"), None)
    curves = {OURS: list(ours), **{f: [r for r in rows if r["family"] == f] for f in BASELINE_FAMILIES}}
    out = []
    for level in cfg.levels:
        helps = {name: help_at(pts, level, alone) if pts else None for name, pts in curves.items()}
        helps[ORACLE] = help_at(baselines["oracle"], level) if baselines["oracle"] else None
        reached = {f: helps[f] for f in BASELINE_FAMILIES if helps[f] is not None}
        best = min(reached, key=reached.get) if reached else None
        ours_h, oracle_h = helps[OURS], helps[ORACLE]
        ratio = ours_h / oracle_h if ours_h is not None and oracle_h else None
        out.append({"level": level, "help": helps, "best_baseline": best, "ratio_to_oracle": ratio})
    return out


def score(ours: Sequence[dict], cfg: TrainingEvalConfig, alone: dict | None = None) -> float:
    """The run's metric (lower is better): Ask4Help's help at ``cfg.metric_level`` success, else
    ``1 +`` the shortfall of its best success (module docstring)."""
    h = help_at(ours, cfg.metric_level, alone)
    if h is not None:
        return h
    best = max([r["success"] for r in ours] + ([alone["success"]] if alone is not None else []))
    return 1.0 + (cfg.metric_level - best)


def _pct(v: float | None) -> str:
    return "not reached" if v is None else f"{100 * v:.1f}%"


def summary_line(frames: int, summary: list[dict], best: dict) -> str:
    """One console line: the help each method needs at each level, Ask4Help / oracle, the best so far."""
    levels = "/".join(f"{100 * s['level']:g}" for s in summary)
    oracle = any(s["help"][ORACLE] is not None for s in summary)
    parts = [
        f"{name} " + " / ".join(_pct(s["help"][name]) for s in summary)
        for name in (OURS, *BASELINE_FAMILIES, *([ORACLE] if oracle else []))
    ]
    if oracle:
        ratios = " / ".join("-" if s["ratio_to_oracle"] is None else f"{s['ratio_to_oracle']:.2f}x" for s in summary)
        parts.append(f"Ask4Help / oracle {ratios}")
    return (
        f"eval @ {frames:,} frames, help at {levels}% success: " + "; ".join(parts) + f"; best {best['score']:.4f} "
        f"at {best['frame']:,} frames"
    )


def scalars(summary: list[dict], value: float, best: float, ours: Sequence[dict]) -> dict[str, float]:
    """TensorBoard scalars of one evaluation: the metric and its best so far, Ask4Help's best success,
    and each method's help at each level where it reaches it."""
    keys = {OURS: "ask4help", "Naive Helper": "naive_helper", "M x N": "mxn", ORACLE: "oracle"}
    out = {"eval/score": value, "eval/best_score": best, "eval/ask4help/best_success": max(r["success"] for r in ours)}
    for s in summary:
        at = f"{100 * s['level']:g}"
        for name, key in keys.items():
            if s["help"][name] is not None:
                out[f"eval/{key}/help_at_{at}"] = s["help"][name]
        if s["ratio_to_oracle"] is not None:
            out[f"eval/ratio_to_oracle_at_{at}"] = s["ratio_to_oracle"]
    return out


METRIC_HELP = (
    "the least help (expert proportion) at which the policy reaches {level:.0%} success on the "
    "evaluation episodes, interpolated along its frontier (1 + the shortfall of its best success "
    "where it never reaches it)"
)


__all__ = [
    "METRIC_HELP",
    "OURS",
    "baseline_measurements",
    "chosen_configs",
    "eval_episodes",
    "eval_problem",
    "help_at",
    "policy_rows",
    "scalars",
    "score",
    "summarise",
    "summary_line",
]
