"""The evaluation configs: what a success-versus-help sweep measures (:class:`SweepConfig`), the
demo's reduced sweep, how the reduced sweep's grid is fitted to a policy and an agent
(:class:`GridProbe`), what a calibration measures (:class:`CalibrationPlan`) and what a training
run measures of its own progress (:class:`TrainingEvalConfig`, ``train --eval-every``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ask4help.config.base import Fraction, NonNegFloat, NonNegInt, PosInt, Seed


@dataclass(frozen=True)
class CalibrationPlan:
    """What ``calibrate`` measures: ``episodes`` of ``split`` (None: calib, or train-ask for a task
    without calib; :func:`ask4help.evaluation.calibration.calibration_split`) drawn or spread with
    ``seed``, on ``envs`` envs of the help loop ``engine`` (``auto``: the batched engine where the
    task has one), every configuration with sampled decisions and at each ask threshold of
    ``thresholds``; the points are measured as jobs of about ``lanes_per_job`` envs each (None:
    ``evaluation.lanes.LANES_PER_LOOP``; the same rows whatever the size)."""

    episodes: int = 400
    seed: int = 0
    envs: int = 16
    engine: str = "auto"
    thresholds: tuple[float, ...] = ()
    split: str | None = None
    lanes_per_job: PosInt | None = None


@dataclass(frozen=True)
class SweepConfig:
    reward_configs: tuple[int, ...] = tuple(range(30))
    nh_p: tuple[float, ...] = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)
    mc_eps: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    ce_eps: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8)
    mn: tuple[int, ...] = (10, 20, 30, 40)
    budget: int = 20
    report_config: int | None = None  # the Ask4Help configuration used in the extra tables
    max_help_targets: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.3)
    success_targets: tuple[float, ...] = (0.9, 0.95)  # --target-success rows (a calibration with counts)
    confidence: float = 0.9  # of the --target-success bound and of the --max-help one
    # how the --max-help rows pick (evaluation/selection.py MAX_HELP_RULES): "bound" (an upper
    # confidence bound of the calibrated help <= F) or "estimate" (the calibrated help itself <= F)
    max_help_rule: Literal["bound", "estimate"] = "bound"
    oracle: bool = True  # the hindsight takeover oracle's curve (evaluation/oracle.py)
    # Ask4Help points at an ask threshold (evaluation/operating_points.py): up to this many of the
    # calibration's thresholded points on its calibrated frontier, spread over success (0: none; a
    # calibration without thresholds has none)
    threshold_points: int = 8
    # then up to this many more, each filling the widest gap of calibrated success left between the
    # swept points (calibration.gap_points; only with threshold_points > 0)
    gap_points: int = 4
    # whether the deployment rows (--max-help / --target-success) may pick thresholded points too
    # (evaluate --pick-thresholds); off: configurations only, which transferred to val more reliably
    deploy_thresholds: bool = False
    # how they pick (evaluation/selection.py SELECTIONS): "auto" is "held-out" with deploy_thresholds
    # (the halves of the calibration: one orders, one tests), else "bound" (one bound per candidate)
    deploy_selection: Literal["auto", "bound", "held-out"] = "auto"
    # other splits on which the deployment rows (--max-help / --target-success, chosen on the calibration)
    # are measured too, e.g. ("test",): the report then shows each target on the sweep's split and on these
    deploy_splits: tuple[str, ...] = ()
    # how the agent's actions are drawn (help/terms.py AGENT_NOISE): "episode", common random numbers
    # (every episode's draws its own, the same under every helper; adds over_ask), or "batch"
    agent_noise: Literal["batch", "episode"] = "episode"
    # configurations swept for each ablation policy (None: reward_configs); a subset keeps the
    # paper-size sweep affordable with several ablations
    ablation_configs: tuple[int, ...] | None = (0, 1, 3, 6, 9, 14, 19, 29)
    # the help loop the points run on (evaluation.evaluate.EVAL_ENGINES; the numbers are the same on
    # either, but for "cached", where float rounding can flip a rare sample)
    engine: Literal["auto", "batched", "reference", "cached"] = "auto"
    repeats: int = 5
    seed: int = 0
    envs: int = 16


DEMO_SWEEP = SweepConfig(
    reward_configs=(0, 1, 3, 6, 9, 14, 19, 29),
    nh_p=(0.05, 0.1, 0.2, 0.4, 0.6),
    mc_eps=(0.1, 0.3, 0.5, 0.7, 0.9),
    ce_eps=(0.0, 0.4, 0.8),
    mn=(10, 40),
    ablation_configs=None,
    repeats=2,
)


@dataclass(frozen=True)
class GridProbe:
    """How a reduced sweep's grid is fitted (:mod:`ask4help.evaluation.grid_fit`): each candidate
    baseline parameter (and, for a policy without a calibration, each reward configuration) is
    measured once on ``episodes`` episodes of the calibration's split (never the sweep's; no more
    than the sweep has), then the
    grid takes the parameters spread over the help they cost; where the help jumps between
    neighbouring candidates of p or eps, their midpoints are probed too, for up to
    ``refine_rounds`` rounds. M x N's candidates (for M and for N) are the fractions
    ``mn_fractions`` of the agent's and of the expert's mean episode lengths on those episodes."""

    episodes: int = 16
    nh_p: tuple[float, ...] = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)
    mc_eps: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    mn_fractions: tuple[float, ...] = (0.25, 0.5, 1.0)
    refine_rounds: int = 3


@dataclass(frozen=True)
class TrainingEvalConfig:
    """What ``train --eval-every`` measures while the policy trains
    (:mod:`ask4help.evaluation.training_eval`): every ``every`` frames (0: never), ``configs`` of the
    policy's reward configurations (spread evenly over them; 0: every one) on ``episodes`` held-out
    episodes of the calibration split, against Naive Helper over ``nh_p``, M x N over ``mn`` x
    ``mn`` and the hindsight oracle (measured once, at the start), each summarised as the help it
    needs at each success level of ``levels``. The run's metric is Ask4Help's help at
    ``metric_level`` success (lower is better); with ``plateau`` > 0 the run ends after that many
    evaluations in a row that did not lower it by more than ``min_delta``."""

    every: NonNegInt = 0
    episodes: PosInt = 32
    plateau: NonNegInt = 0
    min_delta: NonNegFloat = 0.005
    configs: NonNegInt = 8
    levels: tuple[Fraction, ...] = (0.8, 0.9, 0.95)
    metric_level: Fraction = 0.9
    nh_p: tuple[Fraction, ...] = SweepConfig.nh_p
    mn: tuple[PosInt, ...] = SweepConfig.mn
    seed: Seed = 0
    envs: PosInt = 32  # envs of each evaluation's help loop: one episode each at the default episodes
