"""The Ask4Help reward (paper Eq. 1) for one step of a batch of episodes."""

from __future__ import annotations

import numpy as np

from ask4help.config import AskRewardConfig


def ask_rewards(
    cfg: AskRewardConfig,
    reward_config: np.ndarray,
    expert_acted: np.ndarray,
    first_expert_step: np.ndarray,
    failed: np.ndarray,
    succeeded: np.ndarray,
) -> np.ndarray:
    """Per-env reward: r_fail(config) where the episode ended in failure at this step (a wrong End
    or the step limit), r_init_ask on the first expert step of the episode, r_step_ask on every
    expert step, r_success where it ended in success, all divided by the configuration's fail cost
    when ``cfg.scale_by_fail_cost``. All inputs are (B,) arrays."""
    fail_cost = np.asarray(cfg.fail_costs, dtype=np.float64)[reward_config]
    scale = 1.0 / fail_cost if cfg.scale_by_fail_cost else 1.0
    return scale * (
        np.where(failed, -fail_cost, 0.0)
        + np.where(first_expert_step, cfg.r_init_ask, 0.0)
        + np.where(expert_acted, cfg.r_step_ask, 0.0)
        + np.where(succeeded, cfg.r_success, 0.0)
    )


def mean_episode_return(cfg: AskRewardConfig, i: int, metrics: dict) -> float:
    """Mean unscaled return of configuration ``i`` over episodes, from aggregated help metrics:
    the episode's summed reward is linear in ``success``, ``asked_at_all`` and ``expert_actions``
    (the terms of :func:`ask_rewards`), so the mean of the sums is exact."""
    return (-cfg.fail_costs[i] * (1.0 - metrics["success"]) + cfg.r_init_ask * metrics["asked_at_all"]
            + cfg.r_step_ask * metrics["expert_actions"] + cfg.r_success * metrics["success"])
