"""Learning per second of Ask4Help training on the batched engine: a sweep over num_envs,
update_epochs, num_minibatches and the update's replay length seq_len (everything else as
`ask4help train`'s defaults, HELP_PPO).

Each setting trains a fresh policy for the shipped agent on objectnav's train-ask scenes for
``--frames`` frames (learning rate annealed over that length, so every setting gets the same
schedule per frame) and records, every ``--every`` frames, the wall-clock time and the training
window's episode statistics (last 100 episodes per key): success and expert proportion overall,
for the cheap-failure configurations 0-9 and the costly ones 20-29, and the return. Results go to
``OUT.json`` (rewritten after each setting, so an interrupted sweep keeps what it finished) and
``OUT.png`` (success and help against frames and against seconds, one line per setting).

    taskset -c 1 python benchmarks/sweep_help_ppo.py            # the committed sweep (1 core)
    python benchmarks/sweep_help_ppo.py --plot-only             # redraw OUT.png from OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from plot_runs import GROUPS  # noqa: E402  (the groups and the figure of every curve plot)
from plot_runs import plot as plot_curves  # noqa: E402

DEFAULT_OUT = HERE / "results" / "help_ppo_sweep"
# (num_envs, update_epochs, num_minibatches[, seq_len[, refresh_chunk_states]]); the first is today's
# default (no seq_len: each env's whole rollout is one replayed sequence)
SETTINGS = ((16, 4, 4), (32, 4, 4), (64, 4, 4), (64, 2, 2), (128, 4, 4), (128, 2, 4), (256, 4, 4), (256, 4, 8))


def label(s) -> str:
    return (
        f"{s[0]} envs, {s[1]} epochs, {s[2]} minibatches"
        + (f", seq_len {s[3]}" if len(s) > 3 else "")
        + (", refreshed chunk states" if len(s) > 4 and s[4] else "")
    )


def group_mean(stats: dict, key: str, configs) -> float:
    if configs is None:
        return float(stats.get(f"episode/{key}", np.nan))
    vals = [stats[f"episode/config_{c:02d}/{key}"] for c in configs if f"episode/config_{c:02d}/{key}" in stats]
    return float(np.mean(vals)) if vals else float("nan")


def run_setting(setting, frames: int, every: int, seed: int) -> list[dict]:
    import torch

    from ask4help.config import HELP_PPO
    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.tasks import get_task

    torch.set_num_threads(1)
    envs, epochs, minibatches = setting[:3]
    seq_len = setting[3] if len(setting) > 3 else None
    refresh = bool(setting[4]) if len(setting) > 4 else False
    agent, _ = load_agent_or_default(get_task("objectnav"), None)
    cfg = replace(
        HELP_PPO,
        total_steps=frames,
        num_envs=envs,
        update_epochs=epochs,
        num_minibatches=minibatches,
        seq_len=seq_len,
        refresh_chunk_states=refresh,
        checkpoint_every=0,
        seed=seed,
        overlap=False,
    )  # one process, one core: the committed sweep's setting
    t0 = time.perf_counter()
    from ask4help.help.problem import HelpProblem

    tr = help_policy_trainer(HelpProblem(get_task("objectnav"), HelpSetup(), agent), cfg, None, engine="batched")
    per_update = cfg.batch_size()
    chunk = max(1, every // per_update)
    curve = []
    while tr.update < cfg.num_updates():
        stats = tr.train(progress=False, until_update=min(tr.update + chunk, cfg.num_updates()))
        point = {
            "frames": tr.global_step,
            "seconds": time.perf_counter() - t0,
            "return": float(stats.get("episode/return", np.nan)),
        }
        for g, configs in GROUPS.items():
            point[f"success/{g}"] = group_mean(stats, "success", configs)
            point[f"help/{g}"] = group_mean(stats, "expert_proportion", configs)
        curve.append(point)
    tr.close()
    return curve


def plot(results: dict, path: Path) -> None:
    default = label(SETTINGS[0])
    plot_curves(
        {name: run["curve"] for name, run in results["runs"].items()},
        path,
        f"Ask4Help training on the batched engine, objectnav train-ask, {results['frames']:,} frames per "
        f"setting, seed {results['seed']} (training window: last 100 episodes per key)",
        bold=default,
        seconds_label="seconds (1 core)",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=400_000)
    ap.add_argument("--every", type=int, default=16_384, help="frames between curve points")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="path without suffix (.json, .png)")
    ap.add_argument(
        "--only",
        type=str,
        default=None,
        help="settings as E-P-M[-L[-R]],... (L: seq_len; R=1: refresh the chunks' states, "
        "PPOConfig's default; R=0 or absent: the stored states, as the "
        "committed rows without 'refreshed' in their label; default: all)",
    )
    ap.add_argument("--plot-only", action="store_true")
    args = ap.parse_args()
    json_path, png_path = args.out.with_suffix(".json"), args.out.with_suffix(".png")
    if args.plot_only:
        plot(json.loads(json_path.read_text()), png_path)
        return
    settings = SETTINGS if args.only is None else [tuple(int(x) for x in s.split("-")) for s in args.only.split(",")]
    results = {"frames": args.frames, "seed": args.seed, "runs": {}}
    if json_path.exists():  # keep the settings already measured with the same length and seed
        old = json.loads(json_path.read_text())
        if (old.get("frames"), old.get("seed")) == (args.frames, args.seed):
            results = old
    json_path.parent.mkdir(parents=True, exist_ok=True)
    for s in settings:
        curve = run_setting(s, args.frames, args.every, args.seed)
        results["runs"][label(s)] = {"setting": list(s), "curve": curve}
        last = curve[-1]
        print(
            f"{label(s)}: {last['seconds']:.0f} s, {last['frames'] / last['seconds']:,.0f} frames/s, final success "
            f"{last['success/all']:.3f} help {last['help/all']:.3f} (0-9: {last['success/configs 0-9']:.3f} / "
            f"{last['help/configs 0-9']:.3f}; 20-29: {last['success/configs 20-29']:.3f} / "
            f"{last['help/configs 20-29']:.3f})",
            flush=True,
        )
        json_path.write_text(json.dumps(results, indent=1) + "\n")
        plot(results, png_path)


if __name__ == "__main__":
    main()
