"""Deployment: the frozen agent and the Ask4Help policy at the operating point a user asks for
(``--reward-config``, or the calibrated one for ``--max-help`` / ``--target-success``)."""

from __future__ import annotations

from dataclasses import dataclass

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.drift import Promise
from ask4help.help.loading import ModelFiles, default_policy_path, load_deployment
from ask4help.help.problem import HelpProblem
from ask4help.shipped import record_path
from ask4help.tasks import Task


@dataclass(frozen=True)
class TargetDeployment:
    """The operating point ``--max-help`` / ``--target-success`` deployed, and what its calibration
    promised there (what the drift alarm checks, :mod:`ask4help.evaluation.drift`)."""

    reward_config: int
    ask_threshold: float | None
    promise: Promise


def deploy_by_target(
    problem: HelpProblem,
    policy,
    policy_path,
    max_help: float | None = None,
    target_success: float | None = None,
    confidence: float | None = None,
    thresholds: bool = False,
    selection: str = "auto",
) -> TargetDeployment:
    """The calibrated operating point of ``policy`` (the checkpoint ``policy_path``, None: the task's
    shipped one) for ``--max-help`` or ``--target-success`` (calibrating on the calib scenes if the
    policy has no calibration file), with its promise (:func:`calibrated_promise`);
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
        label = select_for_success(
            calibration, target_success, 0.9 if confidence is None else confidence, thresholds, selection
        )
    else:
        label = select_config(calibration, max_help, confidence, thresholds, selection)
    reward_config, ask_threshold = parse_point(label)
    return TargetDeployment(
        reward_config, ask_threshold, calibrated_promise(calibration, label, max_help, target_success, confidence)
    )


def config_for_target(*args, **kwargs) -> tuple[int, float | None]:
    """``(reward_config, ask_threshold or None)`` of :func:`deploy_by_target` (the same arguments)."""
    deployed = deploy_by_target(*args, **kwargs)
    return deployed.reward_config, deployed.ask_threshold


def calibrated_promise(
    calibration: dict,
    label,
    max_help: float | None = None,
    target_success: float | None = None,
    confidence: float | None = None,
) -> Promise:
    """What deploying the operating point ``label`` of ``calibration`` promises: success at least
    ``target_success`` (else the point's Clopper-Pearson lower bound at ``confidence``, default 0.9)
    and help at most ``max_help`` (else the point's empirical-Bernstein upper bound); a bound the
    calibration cannot give (a file without counts, a point it lacks) is not promised (None)."""
    from ask4help.evaluation.operating_points import describe, row_label
    from ask4help.evaluation.selection import help_upper_bound, success_bound

    level = 0.9 if confidence is None else confidence
    row = next((r for r in calibration["configs"] if row_label(r) == label), None)
    counted = row is not None and "successes" in row and "expert_proportion_var" in row
    where = f"{describe(label)}'s calibrated" if row is not None else ""
    success = target_success
    success_source = f"--target-success {target_success:g}" if target_success is not None else ""
    if success is None and counted:
        success = success_bound(calibration, row, level)
        success_source = f"{where} lower bound at confidence {level:g}"
    help_, help_source = max_help, f"--max-help {max_help:g}" if max_help is not None else ""
    if help_ is None and counted:
        help_ = help_upper_bound(calibration, row, level)
        help_source = f"{where} upper bound at confidence {level:g}"
    return Promise(success, help_, success_source, help_source)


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


__all__ = [
    "DeploymentRule",
    "TargetDeployment",
    "calibrated_promise",
    "config_for_target",
    "deploy_by_target",
    "load_ask4help",
]
