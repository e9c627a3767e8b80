"""The Ask4Help reward (paper Eq. 1) for one step of a batch of episodes.

Per env and step, for the episode's reward configuration i (fail cost c_i)::

    r_t = s_i * ( -c_i [episode ends in failure at t] + r_init_ask [first expert step of the episode]
                  + r_step_ask [expert acted at t] + r_success [episode ends in success at t]
                  + task_reward_weight * r_task_t )

with ``r_task_t`` the task env's own ``step()`` reward of step t (whoever acted: agent or expert),
and s_i = 1 / c_i when ``scale_by_fail_cost``, else 1. The dense task term is off by default
(``task_reward_weight = 0``: the paper's ObjectNav reward, and every number computed without it is
unchanged bit for bit); the paper keeps it on RoomR, where rearrangement's task recipe
(``Task.ask_rewards``) sets it to 1 with r_init_ask = -0.5, r_step_ask = -0.02.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ask4help.config import AskRewardConfig


def ask_rewards(
    cfg: AskRewardConfig,
    reward_config: np.ndarray,
    expert_acted: np.ndarray,
    first_expert_step: np.ndarray,
    failed: np.ndarray,
    succeeded: np.ndarray,
    task_reward: np.ndarray | None = None,
) -> np.ndarray:
    """Per-env reward: r_fail(config) where the episode ended in failure at this step (a wrong End
    or the step limit), r_init_ask on the first expert step of the episode, r_step_ask on every
    expert step, r_success where it ended in success, plus ``cfg.task_reward_weight`` x
    ``task_reward`` (the task env's own reward of this step), all divided by the configuration's
    fail cost when ``cfg.scale_by_fail_cost``. All inputs are (B,) arrays. With a weight of 0 the
    task term is left out entirely (not added as zeros), and ``task_reward`` is not needed."""
    fail_cost = np.asarray(cfg.fail_costs, dtype=np.float64)[reward_config]
    scale = 1.0 / fail_cost if cfg.scale_by_fail_cost else 1.0
    total = (
        np.where(failed, -fail_cost, 0.0)
        + np.where(first_expert_step, cfg.r_init_ask, 0.0)
        + np.where(expert_acted, cfg.r_step_ask, 0.0)
        + np.where(succeeded, cfg.r_success, 0.0)
    )
    if cfg.task_reward_weight != 0.0:
        if task_reward is None:
            raise ValueError("task_reward_weight is set: ask_rewards needs the task env's reward of the step")
        total = total + cfg.task_reward_weight * np.asarray(task_reward, dtype=np.float64)
    return scale * total


REWARD_MODES = ("graded", "per-step", "paper", "roomr", "single")  # the recipes of --reward-configs


def reward_recipe(
    grid: str | None, scale: bool | None, task=None, r_init_ask: float | None = None, r_step_ask: float | None = None
) -> AskRewardConfig:
    """The reward configuration of ``ask4help train --reward-configs grid`` (one of
    :data:`REWARD_MODES`; None: the task's default recipe, ``Task.ask_rewards``, else graded), with
    ``--scale-by-fail-cost``, ``--r-init-ask`` and ``--r-step-ask`` applied when given."""
    if grid is None:
        rewards = task.default_ask_rewards() if task is not None else AskRewardConfig()
    else:
        rewards = {
            "graded": AskRewardConfig,
            "per-step": AskRewardConfig.per_step,
            "paper": AskRewardConfig.paper,
            "roomr": AskRewardConfig.roomr,
            "single": AskRewardConfig.single,
        }[grid]()
    given = {
        k: v
        for k, v in (("scale_by_fail_cost", scale), ("r_init_ask", r_init_ask), ("r_step_ask", r_step_ask))
        if v is not None
    }
    return replace(rewards, **given) if given else rewards


def mean_episode_return(cfg: AskRewardConfig, i: int, metrics: dict) -> float:
    """Mean unscaled return of configuration ``i`` over episodes, from aggregated help metrics:
    the episode's summed reward is linear in ``success``, ``asked_at_all`` and ``expert_actions``
    (the terms of :func:`ask_rewards`), so the mean of the sums is exact. With a dense task term
    the episode's summed task reward is read from ``metrics["task_return"]`` (recorded by the help
    loop when ``task_reward_weight`` is set)."""
    value = (
        -cfg.fail_costs[i] * (1.0 - metrics["success"])
        + cfg.r_init_ask * metrics["asked_at_all"]
        + cfg.r_step_ask * metrics["expert_actions"]
        + cfg.r_success * metrics["success"]
    )
    if cfg.task_reward_weight != 0.0:
        value += cfg.task_reward_weight * metrics["task_return"]
    return value
