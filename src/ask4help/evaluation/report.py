"""Sweep outputs: ``results.json``, ``results.csv``, the plots (:mod:`ask4help.evaluation.plots`) and
``report.md``, each written atomically. :func:`read_results` reads a ``results.json`` back, checked
against :data:`ResultsFile`."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Annotated, NotRequired

from pydantic import Field
from typing_extensions import TypedDict

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.burden import BURDEN_FLEET_KEYS
from ask4help.evaluation.compare import (
    baseline_rows,
    beaten_summary,
    compare,
    dominance_findings,
    families,
    level_finding,
    point_name,
)
from ask4help.evaluation.plots import metric_label, plot, plot_metrics
from ask4help.help.terms import BURDEN_METRICS, HELP_METRICS
from ask4help.outputs import write_text_atomic

METRICS = (*HELP_METRICS, *BURDEN_METRICS, *BURDEN_FLEET_KEYS, "over_ask")
COLUMNS = ("method", "param", "split", *METRICS, "episodes", *(f"{k}_std" for k in METRICS))
# deploy_other: the deployment rows measured on other splits than the sweep's (each row names its split)
TABLES = ("points", "ce", "mn", "budget", "ablation", "deploy", "deploy_other")

# one row of a results table: the method, its parameter, every help metric and its std over repeats
ResultRow = TypedDict(
    "ResultRow",
    {
        "method": str,
        "param": int | float | str | None,
        "episodes": Annotated[int, Field(ge=1)],
        "split": NotRequired[str],  # deploy_other rows only
        **{k: float for k in HELP_METRICS},
        **{f"{k}_std": float for k in HELP_METRICS},
        **{
            k: NotRequired[float]
            for k in (*BURDEN_METRICS, *BURDEN_FLEET_KEYS, "over_ask")  # noqa: F821 (a key, not a type)
        },  # older results lack them
        **{
            f"{k}_std": NotRequired[float]
            for k in (*BURDEN_METRICS, *BURDEN_FLEET_KEYS, "over_ask")  # noqa: F821 (a key, not a type)
        },
    },
)
Rows = list[ResultRow]
ResultsFile = TypedDict(
    "ResultsFile",
    {
        "points": Annotated[Rows, Field(min_length=1)],
        **{k: NotRequired[Rows] for k in TABLES if k != "points"},  # noqa: F821 (a key, not a type)
    },
)


def read_results(path: Path) -> tuple[dict, dict]:
    """``(tables, meta)`` of a sweep's ``results.json``; one-line error naming the bad field."""
    from ask4help.validation import parse, read_json_file

    data = read_json_file(path, str(path))
    parse(ResultsFile, data, f"{path} is not a sweep's results.json")
    from ask4help.formats import older_message, run_missing

    older = ["plot_metrics"] * ("plot_metrics" not in data) + run_missing(data.get("run"))
    if older:
        raise Ask4HelpError(older_message(str(path), older, path))
    tables = {k: data[k] for k in TABLES if k in data}
    return tables, {k: v for k, v in data.items() if k not in tables}


SUCCESS_LEVELS = (0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


def write_results(out: Path, results: dict, meta: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps({**meta, **results}, indent=1) + "\n")
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=("table", *COLUMNS), extrasaction="ignore")
    w.writeheader()
    for table, rows in results.items():
        for row in rows:
            w.writerow({"table": table, **row})
    write_text_atomic(out / "results.csv", buf.getvalue())


def _pct(row: dict, key: str) -> str:
    return f"{100 * row[key]:.1f} ± {100 * row[key + '_std']:.1f}"


def _table(rows: list[dict], param_name: str, metrics: list[str]) -> list[str]:
    heads = "".join(f" {metric_label(m)} (%) |" for m in metrics)
    lines = [
        f"| method | {param_name} | EP (%) | SR (%) |{heads} EA | EL | requests | hand-back (%) | "
        "idle, 4 agents (%) |",
        "|---|---|---|---|" + "---|" * len(metrics) + "---|---|---|---|---|",
    ]
    for r in rows:
        handback = f"{100 * r['handback_success']:.1f}" if "handback_success" in r else "n/a"
        idle = f"{100 * r['idle_share_4']:.1f}" if "idle_share_4" in r else "n/a"
        cells = "".join(f" {_pct(r, m) if m in r else 'n/a'} |" for m in metrics)
        lines.append(
            f"| {r['method']} | {r['param']} | {_pct(r, 'expert_proportion')} | {_pct(r, 'success')} |{cells} "
            f"{r['expert_actions']:.1f} | {r['episode_length']:.1f} | {r['help_requests']:.2f} | "
            f"{handback} | {idle} |"
        )
    return lines


def help_needed(points: list[dict], method: str, success: float) -> float | None:
    """The least expert proportion at which ``method`` reaches ``success`` (None if never)."""
    ok = [p["expert_proportion"] for p in points if p["method"] == method and p["success"] >= success]
    return min(ok) if ok else None


def findings(results: dict) -> list[str]:
    """The report's measured claims: at each success level of the report, the help Ask4Help needs
    against the best of every measured baseline (:mod:`ask4help.evaluation.compare`), said plainly
    where a baseline beats it; the best Ask4Help success within 20% help; the deployment rows;
    over-asking; and how many points of each baseline family an Ask4Help point matches."""
    pts = results["points"] + [{**r, "method": "ask4help"} for r in results.get("deploy", [])]
    ours, baselines = [p for p in pts if p["method"] == "ask4help"], baseline_rows(results)
    out = []
    alone = next((p for p in pts if p["method"] == "none"), None)
    if alone is not None:
        out.append(f"The agent alone succeeds in {100 * alone['success']:.1f}% of episodes.")
    levels = [compare(ours, baselines, level) for level in SUCCESS_LEVELS]
    summary = beaten_summary(levels)
    if summary:
        out.append(summary)
    out += [level_finding(c) for c in levels]
    within = [p for p in pts if p["method"] == "ask4help" and p["expert_proportion"] <= 0.2]
    if within:
        best = max(within, key=lambda p: p["success"])
        out.append(
            f"Best Ask4Help success with at most 20% expert proportion: {100 * best['success']:.1f}% "
            f"at {100 * best['expert_proportion']:.1f}% ({_describe(best['param'])})."
        )
    for row in [*results.get("deploy", []), *results.get("deploy_other", [])]:
        flag, _, target = row["method"].partition(" ")
        if flag == "--target-success":
            met = "met" if row["success"] >= float(target) else "MISSED"
            where = f" on {row['split']}" if "split" in row else ""
            share = f"{100 * row['success']:.1f}% success at {100 * row['expert_proportion']:.1f}% expert proportion"
            out.append(
                f"--target-success {target}{where}: {_describe(row['param'])} reached {share}"
                + (f" ({met})." if where else f" on this split ({met}).")
            )
    for level in (0.8, 0.9):  # over-asking at equal success (sweeps with --agent-noise episode)
        first = {
            m: min(
                (p for p in pts if p["method"] == m and p["success"] >= level and "over_ask" in p),
                key=lambda p: p["expert_proportion"],
                default=None,
            )
            for m in ("ask4help", "mc")
        }
        if all(first.values()):
            a, mc = first["ask4help"], first["mc"]
            out.append(
                f"Over-asking at {level:.0%} success: Ask4Help asks in {100 * a['over_ask']:.1f}% of episodes "
                f"the agent alone would have succeeded, Model Confusion in {100 * mc['over_ask']:.1f}%."
            )
    out += dominance_findings(ours, baselines)
    return out


def _describe(param) -> str:
    """``configuration 13`` or ``configuration 13 at ask threshold 0.88`` (an Ask4Help row's param)."""
    from ask4help.evaluation.operating_points import describe

    try:
        return describe(param)
    except Ask4HelpError:
        return f"configuration {param}"


def dominated(point: dict, ours: list[dict]) -> bool:
    """Whether some Ask4Help point needs no more help than ``point`` and succeeds at least as often."""
    return any(a["expert_proportion"] <= point["expert_proportion"] and a["success"] >= point["success"] for a in ours)


def target_checks(
    results: dict, calibration: dict | None, confidence: float = 0.9, thresholds: bool = False, selection: str = "auto"
) -> list[dict]:
    """For each ``--target-success`` deployment row: the resampled check of its promise
    (:func:`ask4help.evaluation.coverage.target_misses`) against this split's measured success
    per configuration. Empty without a calibration that holds per-episode outcomes."""
    from ask4help.evaluation.coverage import has_outcomes, target_misses

    if calibration is None or not has_outcomes(calibration):
        return []
    rows = [r for r in results.get("deploy", []) if r["method"].startswith("--target-success ")]
    # success by operating point: a configuration i, or "i@t" at an ask threshold
    measured = {
        p["param"]: p["success"]
        for p in results["points"] + results.get("deploy", [])
        if (p["method"] == "ask4help" or p["method"].startswith("--")) and isinstance(p["param"], (int, str))
    }
    out = []
    for r in rows:
        target = float(r["method"].split()[1])
        check = target_misses(calibration, target, confidence, measured, thresholds=thresholds, selection=selection)
        other = {o["split"]: o for o in results.get("deploy_other", []) if o["method"] == r["method"]}
        out.append(
            {
                **check,
                "chosen": r["param"],
                "success": r["success"],
                "expert_proportion": r["expert_proportion"],
                "other_splits": {
                    s: {"success": o["success"], "expert_proportion": o["expert_proportion"]} for s, o in other.items()
                },
            }
        )
    return out


def deploy_splits(results: dict) -> list[str]:
    """The other splits the deployment rows were measured on, in order."""
    return list(dict.fromkeys(r["split"] for r in results.get("deploy_other", [])))


def _target_table(checks: list[dict], others: list[str], pool: str) -> list[str]:
    extra_head = "".join(f" success on {s} | EP on {s} |" for s in others)
    lines = [
        "| target | confidence | chosen config | success here | EP here |" + extra_head + f" missed ({pool} pool) | "
        "missed (this split) | abstained | allowed |",
        "|---|---|---|---|---|" + "---|---|" * len(others) + "---|---|---|---|",
    ]
    for c in checks:
        split_miss = c.get("missed_on_split", float("nan"))
        extra = ""
        for s in others:
            o = c["other_splits"].get(s)
            extra += (
                " n/a | n/a |" if o is None else f" {100 * o['success']:.1f}% | {100 * o['expert_proportion']:.1f}% |"
            )
        lines.append(
            f"| {c['target']:g} | {c['confidence']:g} | {c['chosen']} | {100 * c['success']:.1f}% | "
            f"{100 * c['expert_proportion']:.1f}% |{extra} {100 * c['missed_on_pool']:.1f}% | "
            f"{'n/a' if split_miss != split_miss else f'{100 * split_miss:.1f}%'} | "
            f"{100 * c['abstained']:.1f}% | {100 * c['allowed']:.0f}% |"
        )
    return lines


def _help_needed_table(curve: list[dict], baselines: list[dict]) -> list[str]:
    """The least help each method needs per success level: Ask4Help, every measured baseline family,
    the best of them with Ask4Help's ratio to it, and the oracle."""
    fams = families(baselines)
    lines = [
        "## Help needed for a success level",
        "",
        "The least expert proportion at which each method reaches the success level. Every baseline the sweep "
        "measured has a column (M x N and the budget rows included); the best baseline is the one needing the "
        "least help, and Ask4Help / best baseline above 1 means that baseline beats Ask4Help there. The oracle "
        "is the hindsight takeover oracle (a bound for helpers that take over once and keep the expert to the "
        "end; a helper that hands back can need less, see evaluation/oracle.py), and the last column Ask4Help's "
        "help over the oracle's.",
        "",
        "| success | Ask4Help EP |"
        + "".join(f" {f} EP |" for f in fams)
        + " best baseline | Ask4Help / best baseline | oracle EP | Ask4Help / oracle |",
        "|---|---|" + "---|" * len(fams) + "---|---|---|---|",
    ]
    ours = [p for p in curve if p["method"] == "ask4help"]
    for level in SUCCESS_LEVELS:
        c = compare(ours, baselines, level)
        oracle = help_needed(curve, "oracle", level)
        a = None if c.ours is None else c.ours["expert_proportion"]
        cells = [
            "never" if v is None else f"{100 * v:.1f}%"
            for v in (a, *(None if r is None else r["expert_proportion"] for r in c.per_family.values()))
        ]
        best = "none reaches it" if c.best is None else point_name(c.best)
        vs_best = "n/a" if c.ratio is None else f"{c.ratio:.2f}x"
        vs_oracle = "n/a" if a is None or not oracle else f"{a / oracle:.1f}x"
        lines.append(
            f"| {level:.0%} | "
            + " | ".join(cells)
            + f" | {best} | {vs_best} | "
            + ("never" if oracle is None else f"{100 * oracle:.1f}%")
            + f" | {vs_oracle} |"
        )
    return lines


def write_report(
    out: Path, results: dict, meta: dict, findings: list[str] | None = None, calibration: dict | None = None
) -> Path:
    points = results["points"]
    # the --max-help rows are Ask4Help points too (configurations the grid may not hold)
    curve = points + [{**r, "method": "ask4help"} for r in results.get("deploy", [])]
    metrics = plot_metrics(meta)
    cal_split = (calibration or {}).get(
        "split", "train-ask"
    )  # where deployment chose (files before 2026-12-22: train-ask)
    baselines = baseline_rows(results)
    plot(out, curve, "success", "success_vs_help.png", results.get("ablation"), baselines)
    for metric in metrics:
        plot(out, curve, metric, f"{metric}_vs_help.png", results.get("ablation"), baselines)
    lines = [f"# Ask4Help report: {meta.get('task')} / {meta.get('split')}", ""]
    lines += [f"- {k}: {v}" for k, v in meta.items() if k != "run"]  # the whole run is in results.json
    lines += [
        "",
        " ".join(
            ["![success vs help](success_vs_help.png)"]
            + [f"![{metric_label(m)} vs help]({m}_vs_help.png)" for m in metrics]
        ),
        "",
    ]
    lines += _help_needed_table(curve, baselines)
    lines += ["", "## Trade-off points (mean ± std over repeats)", ""]
    lines += _table(points, "param (config i / p / eps)", metrics)
    lines += _extra_tables(results, metrics, cal_split, _max_help_rule(meta))
    lines += _target_section(results, meta, calibration, cal_split)
    if findings:
        lines += ["", "## Findings", ""] + [f"- {f}" for f in findings]
    path = out / "report.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def _max_help_rule(meta: dict) -> str:
    """How the sweep's ``--max-help`` rows picked, in words (sweeps before the rule was recorded: the estimate)."""
    sweep = (meta.get("run") or {}).get("sweep") or {}
    if sweep.get("max_help_rule", "estimate") == "estimate":
        return "--max-help by the calibration's point estimate"
    return f"--max-help by an upper bound at confidence {float(sweep.get('confidence', 0.9)):g}"


def _extra_tables(results: dict, metrics: list[str], cal_split: str, max_help_rule: str) -> list[str]:
    """The report's tables beyond the trade-off points: CE-eps, M x N, the budget, the ablations and
    the deployment rows (on this split, then on each other split)."""
    sections = (
        ("ce", "Noisy experts CE-eps (Ask4Help at one configuration; paper Table 2 without the human row)", "eps"),
        ("mn", "Heuristic: M agent steps, then N expert steps, then the episode ends", "M x N"),
        ("budget", "Expert available for at most 20 steps per episode", "config / eps"),
        ("ablation", "Ablations: Ask4Help policies trained with other inputs, same configurations", "config i"),
        (
            "deploy",
            f"Deployment by target: --max-help / --target-success (calibrated on {cal_split}; {max_help_rule}) "
            "against what was achieved on this split",
            "chosen config",
        ),
    )
    lines = []
    for key, title, param in sections:
        if results.get(key):
            lines += ["", f"## {title}", ""] + _table(results[key], param, metrics)
    for split in deploy_splits(results):
        lines += ["", f"## Deployment by target on {split} (the same configurations, chosen on {cal_split})", ""]
        lines += _table([r for r in results["deploy_other"] if r["split"] == split], "chosen config", metrics)
    return lines


def _target_section(results: dict, meta: dict, calibration: dict | None, cal_split: str) -> list[str]:
    """How often ``--target-success`` misses its target (:func:`target_checks`); empty without checks."""
    sweep = (meta.get("run") or {}).get("sweep") or {}
    checks = target_checks(
        results,
        calibration,
        float(sweep.get("confidence", 0.9)),
        thresholds=bool(sweep.get("deploy_thresholds", False)),
        selection=sweep.get("deploy_selection", "auto"),
    )
    if not checks:
        return []
    among = (
        "an operating point (configurations and ask thresholds)"
        if sweep.get("deploy_thresholds")
        else "a configuration"
    )
    how = (
        "halved as a calibration is, ordering on one half and testing on the other (`--selection held-out`)"
        if checks[0]["selection"] == "held-out"
        else "one bound per candidate (`--selection bound`)"
    )
    lines = [
        "",
        "## Deployment by target: how often the target is missed",
        "",
        f"Over {checks[0]['resamples']} bootstrap resamples of the {checks[0]['episodes']} {cal_split} "
        f"calibration episodes, `--target-success` picks {among} on each, {how}; a miss is a pick whose "
        "success is below the target, on the whole calibration pool (what the bound promises at most "
        "1 - confidence of the time) and on this split (unseen scenes: not covered by the bound). "
        "Abstained: no configuration's bound cleared the target.",
        "",
    ]
    return lines + _target_table(checks, deploy_splits(results), cal_split)
