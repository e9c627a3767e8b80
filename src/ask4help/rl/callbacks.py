"""The side concerns of :meth:`~ask4help.rl.ppo.PPOTrainer.train` as callbacks.

The shape is Stable-Baselines3's ``BaseCallback``: the trainer hands itself to
:meth:`TrainerCallback.init_callback`, then calls the hooks at fixed points of its loop::

    on_training_start(num_updates)
    per update:  wants_state()          (overlap only) after this update's rollout arrived, before
                                        the update; True: the callback reads the rollout state after
                                        the update (``trainer.sync_rollout()``), so the pipeline
                                        drains: no next rollout is started before the update
                 on_metrics(stats)      the update's stats; a callback may add its own (perf/fps)
                 on_update_end()        the update is recorded (``trainer.state.update``,
                                        ``trainer.state.last_stats``): a checkpoint point
    on_training_end()                   the loop ended normally (its last update, or one a callback
                                        stopped it at: ``trainer.stop(reason)`` in ``on_metrics``)
    close()                             always, last (errors too)

:meth:`PPOTrainer.train` always runs :class:`LogCallback` (TensorBoard and the progress bar) and,
with an ``out_dir``, :class:`CheckpointCallback` (``config.json``, checkpoints, the final model)
before any callbacks it is given.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from ask4help.rl.logging import RunLogger
from ask4help.rl.run_dir import MODEL_FILE, model_is_current


class TrainerCallback:
    """Base class: every hook does nothing. ``self.trainer`` is the :class:`PPOTrainer`."""

    trainer: Any = None

    def init_callback(self, trainer: Any) -> None:
        self.trainer = trainer

    def on_training_start(self, num_updates: int) -> None:
        """``train`` starts; the run ends after update ``num_updates`` (``cfg.num_updates``)."""

    def wants_state(self) -> bool:
        """Whether :meth:`on_update_end` of the coming update reads the trainer's rollout state
        (asked when the rollouts run overlapped; ``trainer.update`` is still the update before)."""
        return False

    def on_metrics(self, stats: dict[str, float]) -> None:
        """The update's stats (``train/*`` and ``episode/*``), before they become ``last_stats``;
        the update is counted (``trainer.update``, ``trainer.global_step``) and no callback's
        ``on_update_end`` has run yet (a checkpoint of this update holds what this hook did).
        ``trainer.stop(reason)`` here makes this update the run's last."""

    def on_update_end(self) -> None:
        """The update is done and recorded in ``trainer.state``."""

    def on_training_end(self) -> None:
        """``train`` reached its last update (of the run, or of ``until_update``)."""

    def close(self) -> None:
        """Release what the callback holds (called however ``train`` ends)."""


class CallbackList(TrainerCallback):
    """Several callbacks as one, called in order."""

    def __init__(self, callbacks: Iterable[TrainerCallback]):
        self.callbacks = list(callbacks)

    def init_callback(self, trainer: Any) -> None:
        super().init_callback(trainer)
        for cb in self.callbacks:
            cb.init_callback(trainer)

    def on_training_start(self, num_updates: int) -> None:
        for cb in self.callbacks:
            cb.on_training_start(num_updates)

    def wants_state(self) -> bool:
        return any([cb.wants_state() for cb in self.callbacks])  # every callback asked

    def on_metrics(self, stats: dict[str, float]) -> None:
        for cb in self.callbacks:
            cb.on_metrics(stats)

    def on_update_end(self) -> None:
        for cb in self.callbacks:
            cb.on_update_end()

    def on_training_end(self) -> None:
        for cb in self.callbacks:
            cb.on_training_end()

    def close(self) -> None:
        for cb in self.callbacks:
            cb.close()


def _crossed(every: int, before: int, now: int) -> bool:
    """Whether a multiple of ``every`` frames lies in ``(before, now]``."""
    return bool(every) and now // every > before // every


class LogCallback(TrainerCallback):
    """TensorBoard scalars (``out_dir/tb``, rank 0, every ``cfg.log_every`` frames and at the end)
    and the progress bar; adds ``perf/fps`` to the stats."""

    def __init__(self, progress: bool = True):
        self.progress, self.logger = progress, None

    def on_training_start(self, num_updates: int) -> None:
        tr = self.trainer
        writes = tr.is_main and tr.out_dir is not None
        self.num_updates, self.last_step = num_updates, tr.global_step
        self.logger = RunLogger(
            tr.out_dir / "tb" if writes else None,
            total_steps=tr.cfg.total_steps,
            start_step=tr.global_step,
            progress=self.progress,
            enabled=tr.is_main,
        )
        tr.logger = self.logger  # other callbacks log through it (ask4help.evaluation.training_eval)

    def on_metrics(self, stats: dict[str, float]) -> None:
        tr, logger, step = self.trainer, self.logger, self.trainer.global_step
        stats["perf/fps"] = logger.fps(step) if logger.enabled else math.nan
        le = tr.cfg.log_every
        if tr.state.update == self.num_updates or not le or _crossed(le, self.last_step, step):
            logger.scalars(stats, step)
        logger.progress(step, stats)
        self.last_step = step

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None
            self.trainer.logger = None


class CheckpointCallback(TrainerCallback):
    """The run directory's files: ``config.json`` at the start, a resumable checkpoint
    (``checkpoints/step_<N>``) every ``cfg.checkpoint_every`` frames and at the last update (the
    run's, or the one a callback stopped it at), and the final model (also when a run killed
    between its last checkpoint and its model resumes)."""

    def on_training_start(self, num_updates: int) -> None:
        tr = self.trainer
        tr.write_config()
        self.num_updates, self.last_step, self.wrote_model = num_updates, tr.global_step, False

    def _last(self, update: int) -> bool:
        return update == self.num_updates or self.trainer.state.stop_reason is not None

    def _due(self, update: int) -> bool:
        return self._last(update) or _crossed(
            self.trainer.cfg.checkpoint_every, self.last_step, self.trainer.global_step
        )

    def wants_state(self) -> bool:
        return self._due(self.trainer.state.update + 1)

    def on_update_end(self) -> None:
        tr = self.trainer
        if self._due(tr.state.update):
            tr.sync_rollout()  # drained: the checkpoint is the sequential trainer's state
            tr.save_checkpoint(tr.out_dir / "checkpoints" / f"step_{tr.global_step:012d}")
            if self._last(tr.state.update) and tr.is_main:
                tr.save_model(tr.out_dir / MODEL_FILE)
                self.wrote_model = True
        self.last_step = tr.global_step

    def on_training_end(self) -> None:
        tr = self.trainer
        # killed after its final checkpoint and before its model: resuming runs no update
        if (
            tr.is_main
            and (tr.state.update >= self.num_updates or tr.state.stop_reason is not None)
            and not self.wrote_model
            and not model_is_current(tr.out_dir / MODEL_FILE, tr.global_step)
        ):
            tr.save_model(tr.out_dir / MODEL_FILE)


__all__ = ["CallbackList", "CheckpointCallback", "LogCallback", "TrainerCallback"]
