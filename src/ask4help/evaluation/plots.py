"""A sweep's plots: ``success_vs_help.png`` and one ``<metric>_vs_help.png`` per metric of the task's
``plot_metrics`` (matplotlib with the headless Agg backend), each written atomically."""

from __future__ import annotations

import io
import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ask4help.evaluation.compare import REFERENCES, baseline_rows, families, frontier  # noqa: E402
from ask4help.outputs import write_bytes_atomic  # noqa: E402

LABELS = {
    "ask4help": "Ask4Help",
    "ask4help@": "Ask4Help at an ask threshold",
    "nh": "Naive Helper",
    "mc": "Model Confusion",
    "none": "agent alone",
    "expert": "expert alone",
    "oracle": "takeover oracle",
}
STYLE = {"ask4help": "o-", "ask4help@": "D-", "oracle": "k-"}
BASELINE_STYLE = {"Naive Helper": "s--", "Model Confusion": "^--"}  # other families: the next of a cycle


def metric_label(metric: str) -> str:
    return {"success": "success rate", "spl": "SPL"}.get(metric, metric.replace("_", " "))


def plot_metrics(meta: dict) -> list[str]:
    """The metrics plotted against help beside success (recorded by the sweep; SPL, the task default, when
    ``meta`` names none)."""
    found = meta.get("plot_metrics")
    return [m for m in found if isinstance(m, str)] if isinstance(found, list) else ["spl"]


def at_threshold(row: dict) -> bool:
    """Whether a result row is an Ask4Help operating point at an ask threshold (param ``"i@t"``)."""
    return isinstance(row.get("param"), str) and "@" in row["param"]


def plot(
    out: Path,
    points: list[dict],
    metric: str,
    filename: str,
    ablation: list[dict] | None = None,
    baselines: list[dict] | None = None,
) -> list[str]:
    """``metric`` against expert proportion for every method; rows without the metric (an oracle
    that does not measure a task metric) are left out. Every baseline family of ``baselines``
    (:func:`ask4help.evaluation.compare.baseline_rows`; default: those of ``points``) is drawn as its
    frontier, its other points as faint markers. Returns the legend's labels."""
    base = baseline_rows({"points": points}) if baselines is None else baselines
    base = [b for b in base if metric in b and b["family"] not in REFERENCES]
    points = [p for p in points if metric in p]
    ablation = [p for p in ablation or [] if metric in p]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    thresholded = [p for p in points if p["method"] == "ask4help" and at_threshold(p)]
    points = [p for p in points if p not in thresholded] + [{**p, "method": "ask4help@"} for p in thresholded]
    _draw_ours(ax, points, metric)
    _draw_baselines(ax, base, metric)
    labels = _draw_ablations(ax, ablation, metric)
    for method, style in (("none", ":"), ("expert", "-.")):
        for p in points:
            if p["method"] == method:
                ax.axhline(100 * p[metric], linestyle=style, color="grey", label=LABELS[method])
    ax.set_xlabel("expert proportion EP (%)")
    ax.set_ylabel(metric_label(metric) + " (%)")
    ax.set_xlim(0, 100)
    ax.grid(alpha=0.3)
    legend = ax.get_legend_handles_labels()[1]
    if labels:  # long ablation labels: the legend goes below the axes, not over the curves
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, frameon=False)
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    write_bytes_atomic(out / filename, png.getvalue())
    return legend


def _xy(rows: list[dict], metric: str) -> tuple[list[float], list[float]]:
    return [100 * p["expert_proportion"] for p in rows], [100 * p[metric] for p in rows]


def _draw_ours(ax, points: list[dict], metric: str) -> None:
    """The oracle's and Ask4Help's curves (configurations, and operating points at an ask threshold)."""
    for method in ("oracle", "ask4help", "ask4help@"):
        rows = sorted((p for p in points if p["method"] == method), key=lambda p: p["expert_proportion"])
        if rows:
            ax.errorbar(
                *_xy(rows, metric),
                yerr=[100 * p[f"{metric}_std"] for p in rows],
                fmt=STYLE[method],
                label=LABELS[method],
                capsize=2,
                markersize=4,
            )


def _draw_baselines(ax, base: list[dict], metric: str) -> None:
    """Each baseline family's frontier, its other points as faint markers of the same style."""
    others = itertools.cycle(("v--", "<--", ">--", "p--", "h--", "8--"))
    for fam in families(base):
        rows = [b for b in base if b["family"] == fam]
        front = frontier(rows, metric)
        drawn = ax.errorbar(
            *_xy(front, metric),
            yerr=[100 * p.get(f"{metric}_std", 0.0) for p in front],
            fmt=BASELINE_STYLE.get(fam) or next(others),
            capsize=2,
            markersize=4,
            label=fam if len(front) == len(rows) else f"{fam} (frontier of {len(rows)} points)",
        )
        rest = [r for r in rows if r not in front]
        if rest:
            ax.plot(
                *_xy(rest, metric),
                linestyle="none",
                marker=drawn.lines[0].get_marker(),
                color=drawn.lines[0].get_color(),
                alpha=0.3,
                markersize=4,
            )


def _draw_ablations(ax, ablation: list[dict], metric: str) -> list[str]:
    """One dotted curve per ablation policy; returns their labels."""
    labels = list(dict.fromkeys(p["method"] for p in ablation))
    for label, fmt in zip(labels, itertools.cycle(("d:", "v:", "P:", "X:", "*:", "h:"))):
        rows = sorted((p for p in ablation if p["method"] == label), key=lambda p: p["expert_proportion"])
        ax.errorbar(
            *_xy(rows, metric),
            yerr=[100 * p[f"{metric}_std"] for p in rows],
            fmt=fmt,
            label=label.replace("ask4help", "Ask4Help"),
            capsize=2,
            markersize=4,
            alpha=0.8,
        )
    return labels
