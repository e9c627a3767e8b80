"""The config of ``ask4help improve`` (learning from the help): how each round deploys, fine-tunes
the agent on the help it got, re-fits and re-calibrates the asker, and measures
(:mod:`ask4help.improve`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ask4help.config.base import Fraction, NonNegFloat, NonNegInt, PosFloat, PosInt, Seed


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning the frozen agent on the help it received (HG-DAgger, Kelly et al. 2019): cross-entropy
    to the expert's action on every step where the expert acted, through the agent's recurrent state
    along the recorded episode; on the agent's own steps a KL term to the previous round's agent
    (``kl_weight``, against forgetting what it did well), except on the ``pre_request_window`` agent
    steps just before a request for help (the steps that led to it: Sirius, Liu et al. 2023, weights
    them down). ``aggregate``: train on every round's data so far (DAgger's aggregation), else on this
    round's only. ``freeze_encoder``: train the recurrent core and the actor only (built-in agents)."""

    epochs: PosInt = 20
    lr: PosFloat = 1e-3
    minibatch_episodes: PosInt = 32
    kl_weight: NonNegFloat = 0.1
    pre_request_window: NonNegInt = 4
    aggregate: bool = True
    freeze_encoder: bool = False
    max_grad_norm: PosFloat = 1.0


@dataclass(frozen=True)
class ImproveConfig:
    """One ``ask4help improve`` run.

    Each round deploys the previous round's agent and asker on ``episodes_per_round`` episodes of
    ``deploy_split`` (a training split: never calib, val or test), at the operating point its
    calibration picks for ``target_success`` (or ``max_help``) at ``confidence``; records every step;
    fine-tunes the agent (``finetune``); re-fits the asker for ``asker_steps`` PPO frames, from the
    previous one (``asker_init`` ``warm``) or from scratch with the previous one's recipe
    (``fresh``), its rollouts overlapping its updates (``asker_overlap``: one update of policy lag,
    as ``ask4help train`` on CPU) or not, ``asker_candidates`` times with other seeds where it is
    more than 1, keeping the candidate whose calibration needs the least help for the deployment
    rule; re-calibrates it on ``calibration_episodes`` calib episodes (its configurations, and each
    at ``thresholds``); and measures the agent alone and the calibrated points on
    ``measure_episodes`` val and test episodes (None: all), with the hindsight oracle on test
    (``oracle``)."""

    rounds: PosInt = 3
    episodes_per_round: PosInt = 300
    target_success: Fraction | None = 0.95
    max_help: Fraction | None = None
    confidence: Fraction = 0.9
    deploy_split: str = "train-agent"  # the CLI's default: train-agent where the task has it, else train-ask
    finetune: FinetuneConfig = FinetuneConfig()
    asker_steps: PosInt = 300_000
    asker_init: Literal["warm", "fresh"] = "warm"
    asker_overlap: bool = True  # False: each rollout from the policy being updated (train --no-overlap)
    asker_candidates: PosInt = 1  # re-fits per round, each calibrated; the best on calib is kept
    calibration_episodes: PosInt = 400
    thresholds: tuple[Fraction, ...] = (0.982, 0.953, 0.881, 0.731, 0.5, 0.269, 0.119, 0.047, 0.018)
    measure_episodes: PosInt | None = None
    oracle: bool = True
    levels: tuple[Fraction, ...] = (0.9, 0.95, 0.99)
    asker: Literal["ask4help", "nh"] = "ask4help"  # nh: the same loop with Naive Helper at the same help
    engine: Literal["auto", "batched", "reference", "cached"] = "auto"
    envs: PosInt = 16
    seed: Seed = 0
