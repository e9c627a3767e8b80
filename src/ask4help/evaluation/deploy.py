"""Deployment: the frozen agent and the Ask4Help policy at the operating point a user asks for
(``--reward-config``, or the calibrated one for ``--max-help`` / ``--target-success``)."""

from __future__ import annotations

from dataclasses import dataclass

from ask4help.errors import Ask4HelpError
from ask4help.help.loading import ModelFiles, default_policy_path, load_deployment
from ask4help.help.problem import HelpProblem
from ask4help.shipped import record_path
from ask4help.tasks import Task


def config_for_target(
    problem: HelpProblem,
    policy,
    policy_path,
    max_help: float | None = None,
    target_success: float | None = None,
    confidence: float | None = None,
    thresholds: bool = False,
    selection: str = "auto",
) -> tuple[int, float | None]:
    """The calibrated operating point of ``policy`` (the checkpoint ``policy_path``, None: the task's
    shipped one) for ``--max-help`` or ``--target-success`` (calibrating on the calib scenes if the
    policy has no calibration file): ``(reward_config, ask_threshold or None)``;
    ``thresholds``: among every calibrated operating point, else (the default) among the
    configurations with sampled decisions (ask_threshold None); ``selection``: how
    (:data:`ask4help.evaluation.selection.SELECTIONS`)."""
    from ask4help.evaluation.calibration import calibrate, load_calibration
    from ask4help.evaluation.selection import select_config, select_for_success

    calibration = load_calibration(
        policy_path or default_policy_path(problem.task), len(problem.setup.rewards.fail_costs)
    )
    if calibration is None:
        calibration = calibrate(problem, policy)
    from ask4help.evaluation.operating_points import parse_point

    if target_success is not None:
        return parse_point(
            select_for_success(
                calibration, target_success, 0.9 if confidence is None else confidence, thresholds, selection
            )
        )
    return parse_point(select_config(calibration, max_help, confidence, thresholds, selection))


@dataclass(frozen=True)
class DeploymentRule:
    """How a deployment picks its reward configuration: one of ``--reward-config``, ``--max-help``
    and ``--target-success`` (with ``confidence``; checked by :func:`load_ask4help`); ``default``:
    none was given and the command deploys its default."""

    reward_config: int | None = None
    max_help: float | None = None
    target_success: float | None = None
    confidence: float | None = None
    default: bool = False

    def check_one(self) -> None:
        """Refuse (one line) more than one of ``--reward-config``, ``--max-help`` and ``--target-success``."""
        flags = (("--reward-config", self.reward_config), ("--max-help", self.max_help))
        given = [f for f, v in (*flags, ("--target-success", self.target_success)) if v is not None]
        if len(given) > 1:
            raise Ask4HelpError(
                f"give one of --reward-config, --max-help and --target-success, not {' and '.join(given)}"
            )

    def describe(self) -> str:
        if self.target_success is not None:
            text = f"--target-success {self.target_success:g} at confidence {self.confidence:g}"
            if self.default:
                text += " (the default: none of --reward-config, --max-help and --target-success was given)"
            return text
        if self.max_help is not None:
            return f"--max-help {self.max_help:g}" + (
                f" at confidence {self.confidence:g}"
                if self.confidence is not None
                else " (the calibration's point estimate)"
            )
        return f"--reward-config {self.reward_config}"


def load_ask4help(task: Task, files: ModelFiles, rule: DeploymentRule) -> dict:
    """The frozen agent and the Ask4Help policy at one reward configuration (``--reward-config``, or
    the calibrated one for ``--max-help`` / ``--target-success``), as ``ask4help evaluate --helper
    ask4help`` loads them."""
    problem, net, agent_path = load_deployment(task, files)
    reward_config, max_help, target_success = rule.reward_config, rule.max_help, rule.target_success
    policy = files.policy
    frozen, setup, predictor = problem.agent, problem.setup, problem.success_predictor
    n = len(setup.rewards.fail_costs)
    rule.check_one()
    if max_help is not None or target_success is not None:
        # the page deploys a configuration's sampled decisions (its trials record the configuration)
        reward_config, _ = config_for_target(problem, net, policy, max_help, target_success, rule.confidence)
    if reward_config is None:
        raise Ask4HelpError(f"give --reward-config I (0..{n - 1}), --max-help F or --target-success S")
    if not 0 <= reward_config < n:
        raise Ask4HelpError(f"--reward-config {reward_config} out of range; expected 0..{n - 1}")
    return {
        "agent": frozen,
        "agent_path": agent_path,
        "policy": net,
        "setup": setup,
        "predictor": predictor,
        "problem": problem,
        "reward_config": reward_config,
        "policy_path": record_path(policy or default_policy_path(task)),
    }


__all__ = ["DeploymentRule", "config_for_target", "load_ask4help"]
