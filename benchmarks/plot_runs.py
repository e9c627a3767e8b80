"""Learning curves of finished `ask4help train` runs from their TensorBoard logs: the training
window's success and expert proportion (overall, configurations 0-9 where failure is cheap, 20-29
where it is costly) against frames and against wall-clock seconds since the run's first log, one
line per run, and the same numbers as JSON beside the figure.

    python benchmarks/plot_runs.py runs/seq_s0 runs/ov_s0 --label sequential --label overlap \\
        --out benchmarks/results/help_overlap
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

GROUPS = {"all": None, "configs 0-9": range(0, 10), "configs 20-29": range(20, 30)}


def read_curve(run_dir: Path) -> list[dict]:
    """One point per logged step: frames, seconds, success and help per group."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    if "episode/success" not in tags:
        raise SystemExit(f"error: {run_dir}/tb has no episode/success scalars: not an `ask4help train` run")
    series = {t: {e.step: (e.wall_time, e.value) for e in acc.Scalars(t)} for t in tags if t.startswith("episode/")}
    steps = sorted(series["episode/success"])
    t0 = series["episode/success"][steps[0]][0]
    curve = []
    for s in steps:
        point = {"frames": s, "seconds": series["episode/success"][s][0] - t0}
        for g, configs in GROUPS.items():
            for metric, key in (("success", "success"), ("help", "expert_proportion")):
                names = [f"episode/{key}"] if configs is None else [f"episode/config_{c:02d}/{key}" for c in configs]
                vals = [series[n][s][1] for n in names if n in series and s in series[n]]
                point[f"{metric}/{g}"] = float(np.mean(vals)) if vals else float("nan")
        curve.append(point)
    return curve


def plot(
    curves: dict[str, list[dict]],
    path: Path,
    title: str,
    bold: str | None = None,
    seconds_label: str = "seconds since the first log",
) -> None:
    """Success and help per group against frames and seconds, one line per curve (``bold``: the one
    drawn thicker). ``benchmarks/sweep_help_ppo.py`` draws its sweeps with it too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 4, figsize=(22, 13))
    for r, g in enumerate(GROUPS):
        for c, (metric, xkey) in enumerate(
            (("success", "frames"), ("help", "frames"), ("success", "seconds"), ("help", "seconds"))
        ):
            ax = axes[r, c]
            for name, curve in curves.items():
                ax.plot(
                    [p[xkey] for p in curve],
                    [p[f"{metric}/{g}"] for p in curve],
                    label=name,
                    lw=2.5 if name == bold else 1.4,
                )
            ax.set_title(f"{metric} ({'expert proportion' if metric == 'help' else 'rate'}), {g}")
            ax.set_xlabel("frames" if xkey == "frames" else seconds_label)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--label", action="append", default=None, help="one per run (default: the directory name)")
    ap.add_argument("--out", type=Path, required=True, help="path without suffix (.json, .png)")
    ap.add_argument(
        "--title", default="Ask4Help training, objectnav train-ask (training window: last 100 episodes per key)"
    )
    args = ap.parse_args()
    labels = args.label or [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        raise SystemExit(f"error: {len(args.runs)} runs need {len(args.runs)} --label, got {len(labels)}")
    curves = {name: read_curve(run) for name, run in zip(labels, args.runs)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(curves, indent=1) + "\n")
    plot(curves, args.out.with_suffix(".png"), args.title)
    for name, curve in curves.items():
        last = curve[-1]
        print(
            f"{name}: {last['frames']:,} frames in {last['seconds']:.0f} s; final window success "
            f"{last['success/all']:.3f} help {last['help/all']:.3f} (0-9: {last['success/configs 0-9']:.3f} / "
            f"{last['help/configs 0-9']:.3f}; 20-29: {last['success/configs 20-29']:.3f} / "
            f"{last['help/configs 20-29']:.3f})"
        )


if __name__ == "__main__":
    main()
