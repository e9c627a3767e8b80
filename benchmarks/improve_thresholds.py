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

``--calib FILE`` (with ``--policy``) also calibrates that asker on the calib scenes as the loop
calibrates a candidate of ``--asker-candidates`` (``improve.phases.calibrate_asker`` with the run's
own config, its thresholds included), into FILE, and records the help each level needs on calib
under ``calib``: what the loop would compare it by. A FILE already there is read instead, when its
checksums are this asker's and the round's agent's. ``--calib-only`` skips val and test::

    python benchmarks/improve_thresholds.py --run RUN_DIR --rounds 2 --policy P.safetensors \
        --calib P.calibration.json --calib-only --out P.measure.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path


def _calibration(path: Path, problem, policy, run_cfg, executor) -> dict:
    """The asker's calibration on calib: FILE when it is this asker's for this agent, else made into FILE."""
    from ask4help.agents.base import weights_checksum
    from ask4help.improve.phases import calibrate_asker

    if not path.exists():
        return calibrate_asker(problem, policy, run_cfg, path, executor)
    calibration = json.loads(path.read_text())
    mine = {"policy_checksum": weights_checksum(policy), "agent_checksum": weights_checksum(problem.agent)}
    theirs = {k: calibration.get(k) for k in mine}
    if theirs != mine:
        raise SystemExit(f"{path}: a calibration of another asker or agent ({theirs}), expected {mine}")
    return calibration


def main() -> None:
    from ask4help.cli.common import resolve_task
    from ask4help.config import ImproveConfig
    from ask4help.help.loading import load_help_policy
    from ask4help.improve.phases import help_at, measure, write_json
    from ask4help.improve.run import Hooks, _load_round, check_finished, load_run

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished (or partly finished) improve run")
    parser.add_argument("--rounds", type=int, nargs="*", help="rounds to measure (default: every finished one)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policy", type=Path, help="an asker for the round's agent, measured instead of the round's")
    parser.add_argument("--sampled-only", action="store_true", help="the configurations only, no thresholds")
    parser.add_argument("--out", type=Path, help="where to write (default: RUN/thresholds.json)")
    parser.add_argument("--calib", type=Path, help="with --policy: calibrate it on calib as the loop does, into FILE")
    parser.add_argument("--calib-only", action="store_true", help="with --calib: no val and test measurement")
    args = parser.parse_args()
    if args.policy is not None and (args.rounds is None or len(args.rounds) != 1 or args.out is None):
        parser.error("--policy measures one round's agent: give one --rounds R and --out FILE")
    if args.calib is not None and args.policy is None:
        parser.error("--calib calibrates an asker trained apart: give --policy FILE")
    if args.calib_only and args.calib is None:
        parser.error("--calib-only needs --calib FILE")
    cfg, zero = load_run(args.run)
    run_cfg = cfg  # the candidates' calibration: the run's own thresholds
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
        record = out.get(f"round_{r:02d}", {})
        if args.calib is not None:
            calibration = _calibration(args.calib, problem, policy, run_cfg, executor)
            record["calib"] = {
                "episodes": calibration["episodes"],
                "help_at": {f"{level:g}": help_at(calibration["configs"], level) for level in cfg.levels},
            }
            print(f"round {r}: calib: help at {record['calib']['help_at']}", flush=True)
        if not args.calib_only:
            configs = range(len(problem.setup.rewards.fail_costs))
            rows = [{"reward_config": i} for i in configs]
            if not args.sampled_only:
                rows += [{"reward_config": i, "ask_threshold": t} for i in configs for t in cfg.thresholds]
            t0 = time.perf_counter()
            measured = measure(problem, policy, {"configs": rows}, 0, cfg, executor)
            seconds = time.perf_counter() - t0
            record.update(
                points=len(rows),
                seconds=round(seconds, 1),
                **{s: {k: measured[s][k] for k in ("episodes", "help_at", "points")} for s in measured if s != "pick"},
            )
            summary = {s: measured[s]["help_at"] for s in ("val", "test") if s in measured}
            print(f"round {r}: {len(rows)} points in {seconds:.0f} s: help at {summary}", flush=True)
        out[f"round_{r:02d}"] = record
        policy_note = {} if args.policy is None else {"policy": str(args.policy)}
        write_json(out_path, {"machine": platform.processor() or platform.machine(), **policy_note, **out})


if __name__ == "__main__":
    main()
