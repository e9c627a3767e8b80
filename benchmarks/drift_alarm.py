"""The drift alarm (``evaluate --alarm``, ``ask4help.evaluation.drift``) measured two ways.

``--simulate``: Bernoulli episodes against a promised success S, the anytime-valid confidence
sequence (CS) beside a fixed-n Clopper-Pearson (CP) check at the same one-sided level (alpha / 2,
the CS's success side): how often each raises a false alarm at p = S, once at n (CP's guarantee) or
after every episode (CP looked at repeatedly, which its guarantee does not cover), and how many
episodes each needs to detect a success S - delta with probability 0.8.

``--shifts``: the alarm on the real tasks with the shipped checkpoints, ``ask4help evaluate
--helper ask4help --target-success 0.9 --alarm`` under injected shifts, over seeds: the episode at
which it fired (or that it did not). The shifts are importable here for ``--agent`` / ``--task``
(run from the repository root, which ``module:attribute`` references are imported from):

- ``benchmarks.drift_alarm:weaker_objectnav_agent``: the shipped ObjectNav agent with its action
  logits divided by 2 (a temperature of 2: the same weights, so the shipped policy accepts it, but
  its actions are noisier; alone it succeeds in 3% of val episodes instead of 42%);
- ``benchmarks.drift_alarm:bigger_houses``: ObjectNav in 19 x 19 houses of up to 7 rooms (the
  calibration's are 11 x 11, up to 3), the same 150-step limit: new houses unlike the calibration's.

    python benchmarks/drift_alarm.py --simulate
    python benchmarks/drift_alarm.py --shifts --seeds 5
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TEMPERATURE = 2.0


def weaker_objectnav_agent():
    """The shipped ObjectNav agent acting at temperature :data:`TEMPERATURE` (its logits divided)."""
    from ask4help.help.loading import load_agent_or_default
    from ask4help.tasks import get_task

    agent, _ = load_agent_or_default(get_task("objectnav"), None)
    step, step_features = agent.step, agent.step_features

    def hotter(out):
        return replace(out, logits=out.logits / TEMPERATURE)

    agent.step = lambda *a: hotter(step(*a))
    agent.step_features = lambda *a: hotter(step_features(*a))
    return agent


def bigger_houses():
    """ObjectNav (the task the shipped policy was made for, by name) in 19 x 19 houses of up to 7 rooms."""
    from ask4help.config import AskRewardConfig, ObjectNavConfig
    from ask4help.tasks.objectnav import objectnav_task

    base = ObjectNavConfig()
    cfg = replace(base, scene=replace(base.scene, size=19, max_rooms=7))
    return objectnav_task("objectnav", cfg, ask_rewards=AskRewardConfig.per_step)


# --------------------------------------------------------------------------- simulation
def _log_pmf(n: int, p: float) -> np.ndarray:
    k = np.arange(n + 1)
    lg = np.array([math.lgamma(i + 1) for i in range(n + 1)])
    with np.errstate(divide="ignore"):
        return lg[n] - lg - lg[::-1] + k * math.log(p) + (n - k) * math.log1p(-p)


def cp_critical(n_max: int, target: float, level: float) -> np.ndarray:
    """For n = 1..n_max, the largest success count whose one-sided Clopper-Pearson upper bound at
    confidence 1 - level is below ``target`` (-1: none): P_target(X <= k) < level."""
    out = np.full(n_max + 1, -1)
    for n in range(1, n_max + 1):
        cdf = np.cumsum(np.exp(_log_pmf(n, target)))
        below = np.flatnonzero(cdf < level)
        out[n] = below[-1] if below.size else -1
    return out


def cp_power(n: int, p: float, critical: np.ndarray) -> float:
    k = critical[n]
    return float(np.exp(_log_pmf(n, p))[: k + 1].sum()) if k >= 0 else 0.0


def simulate(target: float, alpha: float, horizon: int, runs: int, seed: int) -> dict:
    from ask4help.evaluation.drift import first_rejection

    rng = np.random.default_rng(seed)
    critical = cp_critical(horizon, target, alpha / 2)
    n = np.arange(1, horizon + 1)
    out = {"target": target, "alpha": alpha, "horizon": horizon, "runs": runs, "shifts": []}
    x = (rng.random((runs, horizon)) < target).astype(np.float64)
    cs = first_rejection(x, target, alpha)
    every = (np.cumsum(x, axis=1) <= critical[1:]).any(axis=1)
    out["false_alarm"] = {
        "cs": float((cs > 0).mean()),
        "cp_once_at_horizon": cp_power(horizon, target, critical),
        "cp_every_episode": float(every.mean()),
    }
    for delta in (0.05, 0.1, 0.15, 0.2):
        p = target - delta
        x = (rng.random((runs, horizon)) < p).astype(np.float64)
        t = first_rejection(x, target, alpha).astype(float)
        t[t == 0] = np.inf  # never fired within the horizon
        cp_n = next((m for m in n if cp_power(int(m), p, critical) >= 0.8), None)
        out["shifts"].append(
            {
                "success": p,
                "cs_median": float(np.sort(t)[runs // 2]),
                "cs_80": float(np.sort(t)[math.ceil(0.8 * runs) - 1]),
                "cp_80": None if cp_n is None else int(cp_n),
                "at_n": {
                    str(m): {"cs": float((t <= m).mean()), "cp": cp_power(m, p, critical)}
                    for m in (50, 100, 200, 300)
                    if m <= horizon
                },
            }
        )
    return out


def _episodes(t: float, r: dict) -> str:
    return f"> {r['horizon']}" if math.isinf(t) else f"{t:.0f}"


def print_simulation(r: dict) -> None:
    a, s = r["alpha"], r["target"]
    print(f"promised success {s}, alarm level {a} (success side {a / 2}), {r['runs']} runs of {r['horizon']} episodes")
    fa = r["false_alarm"]
    print(
        f"false alarms at p = {s}: CS {fa['cs']:.4f}; CP once at n = {r['horizon']} {fa['cp_once_at_horizon']:.4f}; "
        f"CP after every episode {fa['cp_every_episode']:.4f}"
    )
    print(
        "| true success | CS: median episodes to alarm | CS: 80% fired by | CP fixed n for 80% power |"
        " detected by 100: CS / CP | by 300: CS / CP |"
    )
    for row in r["shifts"]:
        c100, c300 = row["at_n"].get("100"), row["at_n"].get("300")
        print(
            f"| {row['success']:.2f} | {_episodes(row['cs_median'], r)} | {_episodes(row['cs_80'], r)} | "
            f"{row['cp_80']} | "
            f"{c100['cs']:.2f} / {c100['cp']:.2f} | {c300['cs']:.2f} / {c300['cp']:.2f} |"
        )


# --------------------------------------------------------------------------- shifts on the real tasks
SHIFTS = {
    "unshifted": (),
    "test split": ("--split", "test"),
    "CE-0.2": ("--expert", "corrupted", "--expert-eps", "0.2"),
    "CE-0.5": ("--expert", "corrupted", "--expert-eps", "0.5"),
    "weaker agent": ("--agent", "benchmarks.drift_alarm:weaker_objectnav_agent"),
    "bigger houses": ("--task", "benchmarks.drift_alarm:bigger_houses"),
}


def evaluate_command(shift: tuple, seed: int) -> list[str]:
    task = () if "--task" in shift else ("--task", "objectnav")
    split = () if "--split" in shift else ("--split", "val")
    return [
        sys.executable, "-m", "ask4help", "evaluate", *task, "--helper", "ask4help", "--target-success", "0.9",
        *split, "--seed", str(seed), "--alarm", "--json", *shift,
    ]  # fmt: skip


def run_shifts(seeds: int) -> dict:
    out = {}
    for name, shift in SHIFTS.items():
        fired = []
        for seed in range(seeds):
            done = subprocess.run(evaluate_command(shift, seed), cwd=ROOT, capture_output=True, text=True)
            if done.returncode not in (0, 3):
                raise SystemExit(f"{name} seed {seed}: exit {done.returncode}: {done.stderr.strip()[-300:]}")
            drift = json.loads(done.stdout)["drift"]
            fired.append({"at": drift["rejected_at"], "what": drift["rejected_what"], "episodes": drift["episodes"],
                          "success": drift["success"]["mean"], "help": drift["help"]["mean"]})  # fmt: skip
            print(name, seed, fired[-1], flush=True)
        out[name] = fired
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--simulate", action="store_true")
    parser.add_argument("--shifts", action="store_true")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=4000)
    parser.add_argument("--horizon", type=int, default=1000)
    args = parser.parse_args(argv)
    if args.simulate:
        print_simulation(simulate(0.9, 0.05, args.horizon, args.runs, seed=0))
    if args.shifts:
        print(json.dumps(run_shifts(args.seeds)))


if __name__ == "__main__":
    main()
