"""Measuring the success predictor, and its whole run: collect with the frozen agent, fit with a
holdout, measure on val (the model, data collection and fitting live in ``help/success_predictor.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ask4help.agents.base import FrozenAgent, freeze
from ask4help.config import SuccessPredictorConfig
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.metrics import roc_auc
from ask4help.help.success_predictor import (
    EVAL_SPLIT,
    TRAIN_SPLIT,
    EpisodeBeliefs,
    SuccessPredictor,
    collect_episodes,
    fit_success_predictor,
    predict_episodes,
    split_holdout,
)
from ask4help.tasks import Task


def evaluate_success_predictor(model: SuccessPredictor, episodes: Sequence[EpisodeBeliefs]) -> dict:
    """AUC per step and per episode (at its last step), accuracy at 0.5, base rates, BCE."""
    probs = predict_episodes(model, episodes)
    labels = np.array([e.success for e in episodes], dtype=bool)
    step_p = np.concatenate(probs)
    step_y = np.concatenate([np.full(e.length, e.success, dtype=bool) for e in episodes])
    last_p = np.array([p[-1] for p in probs])
    eps = 1e-7
    clipped = np.clip(step_p, eps, 1 - eps)
    bce = -np.mean(np.where(step_y, np.log(clipped), np.log(1 - clipped)))
    return {
        "auc_step": roc_auc(step_p, step_y),
        "auc_episode_last": roc_auc(last_p, labels),
        "accuracy_step": float(np.mean((step_p >= 0.5) == step_y)),
        "accuracy_episode_last": float(np.mean((last_p >= 0.5) == labels)),
        "base_rate": float(labels.mean()),  # fraction of successful episodes
        "base_rate_step": float(step_y.mean()),  # fraction of steps in successful episodes
        "bce_step": float(bce),
        "episodes": len(episodes),
        "steps": int(step_y.size),
    }


def val_episode_subset(task_obj: Task, limit: int | None):
    """The fixed val episodes of ``task_obj``; with ``limit``, that many spread evenly over the list
    (so over all val scenes, not only the first)."""
    from ask4help.tasks import DRAWN_DEFAULT

    if not task_obj.has_fixed_episodes(EVAL_SPLIT):
        return task_obj.episodes(EVAL_SPLIT, limit or DRAWN_DEFAULT)
    eps = task_obj.episodes(EVAL_SPLIT)
    if limit is None or limit >= len(eps):
        return eps
    if limit < 1:
        raise Ask4HelpError(f"val episodes must be at least 1, got {limit}")
    idx = np.linspace(0, len(eps) - 1, limit).round().astype(int)
    return [eps[i] for i in idx]


def train_success_predictor(
    agent: FrozenAgent,
    task: Task,
    cfg: SuccessPredictorConfig = SuccessPredictorConfig(),
    log: Callable[[str], None] | None = None,
    measure_val: bool = True,
) -> tuple[SuccessPredictor, dict]:
    """Collect train-ask episodes with the frozen agent, fit with a holdout, measure on val (not with
    ``measure_val`` False: ``ask4help improve`` keeps val for its own measurements). Returns the
    frozen predictor and a report ``{"val": ..., "holdout": ..., "train": ..., ...}``."""
    say = log or (lambda s: None)
    say(f"collecting {cfg.episodes} {TRAIN_SPLIT} episodes with the frozen agent")
    data = collect_episodes(
        agent,
        task,
        TRAIN_SPLIT,
        num_episodes=cfg.episodes,
        num_envs=cfg.num_envs,
        seed=cfg.seed,
        agent_argmax=cfg.agent_argmax,
    )
    train, holdout = split_holdout(data, cfg.holdout_fraction, cfg.seed, by_scene=cfg.holdout_by_scene)
    say(f"{len(train)} train / {len(holdout)} holdout episodes, success rate {np.mean([e.success for e in data]):.3f}")
    model, history = fit_success_predictor(train, holdout, cfg, log=log)
    report = {
        "holdout": evaluate_success_predictor(model, holdout),
        "train": evaluate_success_predictor(model, train),
        "best_epoch": history["best_epoch"],
        "epochs_run": len(history["epochs"]),
        "updates": history["updates"],
        "pos_weight": history["pos_weight"],
    }
    if not measure_val:
        return freeze(model), report
    val_eps = val_episode_subset(task, cfg.val_episodes)
    say(f"measuring on {len(val_eps)} {EVAL_SPLIT} episodes")
    val = collect_episodes(
        agent,
        task,
        EVAL_SPLIT,
        episodes=val_eps,
        num_envs=cfg.num_envs,
        seed=cfg.seed + 1,
        agent_argmax=cfg.agent_argmax,
    )
    return freeze(model), {"val": evaluate_success_predictor(model, val), **report}


__all__ = ["evaluate_success_predictor", "train_success_predictor", "val_episode_subset"]
