"""``train --eval-every N``: a trainer callback (Stable-Baselines3's ``EvalCallback`` shape) that
measures the policy against the baselines while it trains, keeps the best policy and (``--stop-on-plateau
P``) ends the run when it stops improving. What it measures is :mod:`ask4help.evaluation.training_eval`'s.

- At the start it measures the baselines and the oracle on the evaluation episodes (once: the run's
  state keeps them, so a resumed run does not measure them again).
- Every ``every`` frames (the first update that crosses a multiple) and at the run's last update it
  measures the policy, logs ``eval/*`` scalars through the trainer's logger (TensorBoard) and one
  console line, and writes the run directory's ``evaluations.json`` (every evaluation, the
  baselines, the best, why the run stopped).
- The policy of the evaluation with the lowest metric so far is ``best.safetensors`` beside the
  run's ``model.safetensors`` (its metadata's ``steps`` is its frame count), described by ``best.json``.
- With ``plateau`` P > 0, the run ends (:meth:`PPOTrainer.stop`: checkpointed with its model like a
  run's last update) after P evaluations in a row none of which lowered the metric by more than
  ``min_delta`` below the last value that did.

Everything it keeps is in the trainer's state (``state.callbacks["eval"]``), saved in every
checkpoint, so ``--resume`` continues it exactly. Evaluations run on rank 0, on copies of the policy
and the frozen agent, with the process's random generators put back afterwards (the training run
is the same with or without evaluations; under overlap with ``plateau``, the rollout pipeline
drains before each evaluation so the run can stop there); the other ranks receive the result.
"""

from __future__ import annotations

import json
import random
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from ask4help.config import TrainingEvalConfig, from_dict, to_dict
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import training_eval as te
from ask4help.help.problem import HelpProblem
from ask4help.rl.callbacks import TrainerCallback

STATE_KEY = "eval"
RECORD_FILE = "evaluations.json"
BEST_MODEL = "best.safetensors"
BEST_RECORD = "best.json"


@contextmanager
def _rng_kept():
    """Put the process's torch, numpy and python generators back as they were."""
    saved = torch.get_rng_state(), np.random.get_state(), random.getstate()
    try:
        yield
    finally:
        torch.set_rng_state(saved[0])
        np.random.set_state(saved[1])
        random.setstate(saved[2])


def _crossed(every: int, before: int, now: int) -> bool:
    return bool(every) and now // every > before // every


class EvalCallback(TrainerCallback):
    """Measure, log, keep the best and stop on a plateau (module docstring)."""

    def __init__(self, problem: HelpProblem, cfg: TrainingEvalConfig):
        if cfg.every <= 0:
            raise Ask4HelpError(f"the evaluation callback needs every > 0 frames, got {cfg.every}")
        self.cfg = cfg
        self.problem = te.eval_problem(problem)  # copied now: the frozen weights
        self.split, self.episodes = te.eval_episodes(self.problem, cfg)

    # ----------------------------------------------------------------- hooks
    def on_training_start(self, num_updates: int) -> None:
        tr = self.trainer
        self.num_updates, self.last_step = num_updates, tr.global_step
        st = tr.state.callbacks.get(STATE_KEY)
        if st is not None and from_dict(TrainingEvalConfig, st["config"], "the run's evaluation state") != self.cfg:
            raise Ask4HelpError("the run's evaluation state was measured with another evaluation config")
        if st is None:
            self._say(
                f"eval: every {self.cfg.every:,} frames on {len(self.episodes)} {self.split} episodes; measuring "
                "Naive Helper, M x N and the oracle on them once"
            )
            args = (self.problem, self.episodes, self.split, self.cfg)
            baselines = self._on_main(lambda: te.baseline_measurements(*args))
            st = {
                "config": to_dict(self.cfg),
                "metric": te.METRIC_HELP.format(level=self.cfg.metric_level),
                "split": self.split,
                "episodes": len(self.episodes),
                "baselines": baselines,
                "evaluations": [],
                "best": None,
                "plateau": {"score": None, "frame": None, "since": 0},
                "stopped": None,
            }
            tr.state.callbacks[STATE_KEY] = st
            self._write_record()
            if baselines["oracle"] is None:
                self._say(f"eval: no oracle for this task ({baselines['oracle_missing']}); no ratios to it")
        elif tr.state.stop_reason is not None:
            self._say(f"eval: this run stopped earlier: {tr.state.stop_reason}")

    def wants_state(self) -> bool:
        # the run may stop after this update: nothing may be in flight then
        return self.cfg.plateau > 0 and _crossed(self.cfg.every, self.last_step, self.trainer.global_step)

    def on_metrics(self, stats: dict[str, float]) -> None:
        tr = self.trainer
        due = _crossed(self.cfg.every, self.last_step, tr.global_step) or tr.state.update == self.num_updates
        self.last_step = tr.global_step
        if due:
            self._evaluate()

    # ----------------------------------------------------------------- one evaluation
    def _on_main(self, measure):
        """``measure()`` on rank 0 (generators kept), its result on every rank."""
        tr, value = self.trainer, None
        if tr.is_main:
            with _rng_kept():
                value = measure()
        return tr.collective.broadcast_object(value)

    def _evaluate(self) -> None:
        tr, cfg = self.trainer, self.cfg
        st = tr.state.callbacks[STATE_KEY]
        baselines, frame, t0 = st["baselines"], tr.global_step, time.perf_counter()
        ours = self._on_main(lambda: te.policy_rows(self.problem, tr.policy, self.episodes, self.split, cfg))
        alone = next((r for r in baselines["rows"] if r["family"] == "agent alone"), None)
        value = te.score(ours, cfg, alone)
        entry = {
            "frame": frame,
            "update": tr.state.update,
            "score": value,
            "summary": te.summarise(ours, baselines, cfg),
            "points": ours,
            "seconds": round(time.perf_counter() - t0, 2),
        }
        st["evaluations"].append(entry)
        improved = st["best"] is None or value < st["best"]["score"]
        if improved:
            st["best"] = {"frame": frame, "update": tr.state.update, "score": value}
        plateau = st["plateau"]
        if plateau["score"] is None or value < plateau["score"] - cfg.min_delta:
            plateau.update(score=value, frame=frame, since=0)
        else:
            plateau["since"] += 1
        if tr.logger is not None:
            tr.logger.scalars(te.scalars(entry["summary"], value, st["best"]["score"], ours), frame)
        self._say(te.summary_line(frame, entry["summary"], st["best"]))
        if cfg.plateau and plateau["since"] >= cfg.plateau and tr.state.update < self.num_updates:
            reason = (
                f"stopped on plateau at {frame:,} frames: the metric did not fall by more than {cfg.min_delta:g} "
                f"below {plateau['score']:.4f} (at {plateau['frame']:,} frames) in {cfg.plateau} evaluations; "
                f"best {st['best']['score']:.4f} at {st['best']['frame']:,} frames"
            )
            st["stopped"] = {"frame": frame, "reason": reason}
            tr.stop(reason)
            self._say(reason)
        if improved:
            self._write_best(entry)
        self._write_record()

    # ----------------------------------------------------------------- files and lines
    def _say(self, line: str) -> None:
        if self.trainer.logger is not None:
            self.trainer.logger.message(line)

    def _files(self) -> Path | None:
        tr = self.trainer
        return tr.out_dir if tr.is_main and tr.out_dir is not None else None

    def _write_record(self) -> None:
        from ask4help.outputs import write_text_atomic

        out = self._files()
        if out is not None:
            st = self.trainer.state.callbacks[STATE_KEY]
            write_text_atomic(out / RECORD_FILE, json.dumps(st, indent=1) + "\n")

    def _write_best(self, entry: dict) -> None:
        from ask4help.outputs import write_text_atomic

        out = self._files()
        if out is not None:
            self.trainer.save_model(out / BEST_MODEL)
            record = {k: entry[k] for k in ("frame", "update", "score", "summary")}
            record["metric"] = te.METRIC_HELP.format(level=self.cfg.metric_level)
            write_text_atomic(out / BEST_RECORD, json.dumps(record, indent=1) + "\n")


# --------------------------------------------------------------------------- from the command's flags
META_KEY = "training_eval"  # where a run's metadata (config.json, every checkpoint) records the config


def eval_config(
    every: int | None,
    episodes: int | None,
    plateau: int | None,
    min_delta: float | None,
    recorded: dict | None = None,
    resume: Path | None = None,
) -> TrainingEvalConfig:
    """The evaluation config of ``train``'s flags (None: not given): a new run's, or (``resume``)
    the one the run recorded (``recorded``: its metadata's entry, None for a run without
    evaluations), every flag given checked against it. One-line :class:`Ask4HelpError` otherwise."""
    import math

    if min_delta is not None and not (math.isfinite(min_delta) and min_delta >= 0):
        raise Ask4HelpError(
            f"--plateau-min-delta is a change of expert proportion: a finite number >= 0, got {min_delta}"
        )
    flags = {"--eval-every": every, "--eval-episodes": episodes, "--stop-on-plateau": plateau}
    flags["--plateau-min-delta"] = min_delta
    if resume is not None:
        cfg = TrainingEvalConfig() if recorded is None else from_dict(TrainingEvalConfig, recorded, "config.json")
        saved = {"--eval-every": cfg.every, "--eval-episodes": cfg.episodes, "--stop-on-plateau": cfg.plateau}
        saved["--plateau-min-delta"] = cfg.min_delta
        diffs = [f"{f} {v:g} (the run's: {saved[f]:g})" for f, v in flags.items() if v is not None and v != saved[f]]
        if diffs:
            raise Ask4HelpError(
                f"--resume {resume}: the run was started otherwise: {'; '.join(diffs)}; leave these flags out to "
                "continue it as it was started"
            )
        return cfg
    if not every:
        given = [f for f in ("--eval-episodes", "--stop-on-plateau", "--plateau-min-delta") if flags[f] is not None]
        if given:
            raise Ask4HelpError(f"{given[0]} sets the evaluations of --eval-every: give --eval-every N (frames) too")
        return TrainingEvalConfig()
    if min_delta is not None and not plateau:
        raise Ask4HelpError("--plateau-min-delta sets --stop-on-plateau: give --stop-on-plateau P too")
    default = TrainingEvalConfig()
    return TrainingEvalConfig(
        every=every,
        episodes=default.episodes if episodes is None else episodes,
        plateau=plateau or 0,
        min_delta=default.min_delta if min_delta is None else min_delta,
    )


def eval_callbacks(trainer, problem: HelpProblem, cfg: TrainingEvalConfig) -> list[TrainerCallback]:
    """The callbacks a ``train`` run with ``cfg`` adds ([] when it does not evaluate), the config
    recorded in the trainer's run metadata (so ``--resume`` takes it from the run)."""
    if cfg.every <= 0:
        return []
    trainer.run_metadata.setdefault("extra", {})[META_KEY] = to_dict(cfg)
    return [EvalCallback(problem, cfg)]


__all__ = [
    "BEST_MODEL",
    "BEST_RECORD",
    "META_KEY",
    "RECORD_FILE",
    "STATE_KEY",
    "EvalCallback",
    "eval_callbacks",
    "eval_config",
]
