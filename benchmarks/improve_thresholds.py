"""The help each success level needs, per round of a finished ``ask4help improve`` run, measured on
every configuration at the ask thresholds too (docs/task-results/improve.md).

A run made with ``--no-thresholds`` calibrates and measures each reward configuration with sampled
decisions only (30 operating points), so its help for a success level is the least help of a
coarse frontier. This measures each finished round's agent and asker (``round_RR/``) on the same
val and test episodes, seed and engine as the run's own measurement, at every configuration with
sampled decisions and at each of ``ImproveConfig``'s default ask thresholds (as a run without
``--no-thresholds`` does), through the run's own ``improve.phases.measure`` (no oracle).

Writes ``DIR/thresholds.json`` (per round: the help at each level on val and test, and every
point's success and help)::

    python benchmarks/improve_thresholds.py --run RUN_DIR [--rounds 0 3] [--workers 2]

``--policy FILE`` measures another asker (e.g. one trained apart for a round's agent) in place of
the round's own, on the same episodes, into ``--out FILE``; ``--sampled-only`` leaves out the
thresholds (the 30 configurations, as a ``--no-thresholds`` run measures them)::

    python benchmarks/improve_thresholds.py --run RUN_DIR --rounds 2 --policy P.safetensors \
        --sampled-only --out P.measure.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    from ask4help.cli.common import resolve_task
    from ask4help.config import ImproveConfig
    from ask4help.help.loading import load_help_policy
    from ask4help.improve.phases import measure, write_json
    from ask4help.improve.run import Hooks, _load_round, check_finished, load_run

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished (or partly finished) improve run")
    parser.add_argument("--rounds", type=int, nargs="*", help="rounds to measure (default: every finished one)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policy", type=Path, help="an asker for the round's agent, measured instead of the round's")
    parser.add_argument("--sampled-only", action="store_true", help="the configurations only, no thresholds")
    parser.add_argument("--out", type=Path, help="where to write (default: RUN/thresholds.json)")
    args = parser.parse_args()
    if args.policy is not None and (args.rounds is None or len(args.rounds) != 1 or args.out is None):
        parser.error("--policy measures one round's agent: give one --rounds R and --out FILE")
    cfg, zero = load_run(args.run)
    task = resolve_task(zero.task)
    cfg = replace(cfg, thresholds=ImproveConfig().thresholds, oracle=False)
    rounds = args.rounds
    if rounds is None:
        rounds = [r for r in range(cfg.rounds + 1) if check_finished(args.run, r) is not None]
    out_path = args.out or args.run / "thresholds.json"
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    executor = Hooks(workers=args.workers).executor()
    for r in rounds:
        problem, policy, _ = _load_round(task, args.run, r)
        if args.policy is not None:  # checked against the round's agent as any policy is
            policy, setup, _ = load_help_policy(args.policy, task, problem.agent, problem.success_predictor)
            problem = replace(problem, setup=setup)
        configs = range(len(problem.setup.rewards.fail_costs))
        rows = [{"reward_config": i} for i in configs]
        if not args.sampled_only:
            rows += [{"reward_config": i, "ask_threshold": t} for i in configs for t in cfg.thresholds]
        t0 = time.perf_counter()
        measured = measure(problem, policy, {"configs": rows}, 0, cfg, executor)
        seconds = time.perf_counter() - t0
        out[f"round_{r:02d}"] = {
            "points": len(rows),
            "seconds": round(seconds, 1),
            **{s: {k: measured[s][k] for k in ("episodes", "help_at", "points")} for s in measured if s != "pick"},
        }
        policy_note = {} if args.policy is None else {"policy": str(args.policy)}
        write_json(out_path, {"machine": platform.processor() or platform.machine(), **policy_note, **out})
        summary = {s: measured[s]["help_at"] for s in ("val", "test") if s in measured}
        print(f"round {r}: {len(rows)} points in {seconds:.0f} s: help at {summary}", flush=True)


if __name__ == "__main__":
    main()
