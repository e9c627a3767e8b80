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
class DeploymentRule:
    """How a deployment picks its reward configuration: one of ``--reward-config``, ``--max-help``
    and ``--target-success`` (with ``confidence``; ``max_help_rule``: how ``--max-help`` picks,
    :data:`ask4help.evaluation.selection.MAX_HELP_RULES`; checked by :meth:`check`); ``default``:
    none was given and the command deploys its default."""

    reward_config: int | None = None
    max_help: float | None = None
    target_success: float | None = None
    confidence: float | None = None
    default: bool = False
    max_help_rule: str = "bound"

    def check_one(self) -> None:
        """Refuse (one line) more than one of ``--reward-config``, ``--max-help`` and ``--target-success``."""
        flags = (("--reward-config", self.reward_config), ("--max-help", self.max_help))
        given = [f for f, v in (*flags, ("--target-success", self.target_success)) if v is not None]
        if len(given) > 1:
            raise Ask4HelpError(
                f"give one of --reward-config, --max-help and --target-success, not {' and '.join(given)}"
            )

    def check(self) -> None:
        """:meth:`check_one`, then an unknown ``--max-help-rule`` or ``--confidence`` with the estimate rule."""
        from ask4help.evaluation.selection import resolve_max_help_rule

        self.check_one()
        if self.max_help is not None:
            resolve_max_help_rule(self.max_help_rule, self.confidence)

    def describe(self) -> str:
        from ask4help.evaluation.selection import DEFAULT_CONFIDENCE

        level = DEFAULT_CONFIDENCE if self.confidence is None else self.confidence
        if self.target_success is not None:
            text = f"--target-success {self.target_success:g} at confidence {level:g}"
            if self.default:
                text += " (the default: none of --reward-config, --max-help and --target-success was given)"
            return text
        if self.max_help is not None:
            if self.max_help_rule == "estimate":
                return f"--max-help {self.max_help:g} --max-help-rule estimate (the calibration's point estimate)"
            return f"--max-help {self.max_help:g} (its upper confidence bound, at confidence {level:g})"
        return f"--reward-config {self.reward_config}"


@dataclass(frozen=True)
class TargetPick:
    """The calibrated operating point a rule picked, one line saying what and by which bound, and
    what its calibration promised there (what the drift alarm checks, :mod:`ask4help.evaluation.drift`)."""

    reward_config: int
    ask_threshold: float | None
    note: str
    promise: Promise | None = None


def pick_for_target(
    problem: HelpProblem,
    policy,
    policy_path,
    rule: DeploymentRule,
    thresholds: bool = False,
    selection: str = "auto",
) -> TargetPick:
    """The calibrated operating point of ``policy`` (the checkpoint ``policy_path``, None: the task's
    shipped one) for the rule's ``--max-help`` or ``--target-success`` (calibrating on the calib
    scenes if the policy has no calibration file); ``thresholds``: among every calibrated operating
    point, else (the default) among the configurations with sampled decisions (ask_threshold None);
    ``selection``: how (:data:`ask4help.evaluation.selection.SELECTIONS`)."""
    from ask4help.evaluation.calibration import calibrate, load_calibration
    from ask4help.evaluation.operating_points import describe, parse_point
    from ask4help.evaluation.selection import DEFAULT_CONFIDENCE, pick_max_help, select_for_success

    rule.check()
    calibration = load_calibration(
        policy_path or default_policy_path(problem.task), len(problem.setup.rewards.fail_costs)
    )
    if calibration is None:
        calibration = calibrate(problem, policy)
    if rule.target_success is not None:
        level = DEFAULT_CONFIDENCE if rule.confidence is None else rule.confidence
        label = select_for_success(calibration, rule.target_success, level, thresholds, selection)
        note = f"success >= {rule.target_success:g} at {100 * level:g}%: {describe(label)}"
        promise = calibrated_promise(calibration, label, None, rule.target_success, rule.confidence)
        return TargetPick(*parse_point(label), note, promise)
    if rule.max_help is None:
        raise Ask4HelpError("give --max-help F or --target-success S")
    pick = pick_max_help(calibration, rule.max_help, rule.confidence, thresholds, selection, rule.max_help_rule)
    promise = calibrated_promise(calibration, pick.label, rule.max_help, None, rule.confidence)
    return TargetPick(*parse_point(pick.label), pick.describe(), promise)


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


def load_ask4help(task: Task, files: ModelFiles, rule: DeploymentRule) -> dict:
    """The frozen agent and the Ask4Help policy at one reward configuration (``--reward-config``, or
    the calibrated one for ``--max-help`` / ``--target-success``), as ``ask4help evaluate --helper
    ask4help`` loads them."""
    problem, net, agent_path = load_deployment(task, files)
    reward_config, policy, note = rule.reward_config, files.policy, ""
    frozen, setup, predictor = problem.agent, problem.setup, problem.success_predictor
    n = len(setup.rewards.fail_costs)
    rule.check()
    if rule.max_help is not None or rule.target_success is not None:
        # the page deploys a configuration's sampled decisions (its trials record the configuration)
        picked = pick_for_target(problem, net, policy, rule)
        reward_config, note = picked.reward_config, picked.note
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
        "deployment": note,  # what --max-help / --target-success picked, and its bound ("" otherwise)
    }


__all__ = ["DeploymentRule", "TargetPick", "calibrated_promise", "load_ask4help", "pick_for_target"]
