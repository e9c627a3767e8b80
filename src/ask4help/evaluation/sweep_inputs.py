"""A sweep's inputs from its files: the task's split and deployment splits checked, the frozen
agent, the Ask4Help policy and its calibration, the ablation and budget policies loaded
(:func:`load_sweep_inputs`), and what the sweep records about them in ``results.json``
(:func:`sweep_meta`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ask4help.config import SweepConfig
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.episodes import select_episodes, spread
from ask4help.evaluation.sweep import Ablation, SweepInputs, describe_inputs
from ask4help.help.loading import default_policy_path, load_agent_or_default, load_policy_or_default
from ask4help.help.problem import HelpProblem
from ask4help.shipped import record_path
from ask4help.tasks import Task


@dataclass(frozen=True)
class SweepFiles:
    """The files a sweep reads; None: the task's shipped agent / policy, or no such ablation."""

    agent: Path | None = None
    policy: Path | None = None
    predictor_policy: Path | None = None  # ablation: a policy trained with the success predictor ...
    success_predictor: Path | None = None  # ... and the predictor it reads
    budget_policy: Path | None = None  # a policy trained under the help budget
    ablation_policies: tuple[Path, ...] = ()  # other policies (other inputs) over the same configurations


def split_episodes(task: Task, split: str, episodes: int | None, seed: int):
    """A sweep's episodes of ``split``: ``episodes`` spread over its fixed list, or drawn by seed."""
    if task.has_fixed_episodes(split):
        return spread(select_episodes(task, split), episodes)
    return select_episodes(task, split, limit=episodes, seed=seed)


def check_sweep_splits(task: Task, split: str, cfg: SweepConfig) -> None:
    """The sweep's split and its ``--deploy-on`` splits are the task's, and the latter not the former."""
    task.check_split(split)
    for other in cfg.deploy_splits:
        if other not in task.splits:
            raise UnknownChoiceError("--deploy-on", other, task.splits)
        if other == split:
            raise Ask4HelpError(f"--deploy-on {other} is the sweep's own --split; give another split (e.g. test)")


def check_threshold_points(task: Task, task_ref: str, policy: Path | None, points: int | None) -> str | None:
    """Whether the policy's calibration has the thresholded points ``--threshold-points`` sweeps
    (``points``; None: not given, the default): given, a policy without them is refused in one line
    naming the command that measures them (nothing to sweep); by default, the one warning line
    saying so (None where there are some, or nothing was asked)."""
    from ask4help.evaluation.calibration import calibration_path, load_calibration

    path = policy or default_policy_path(task)
    if points == 0 or path is None or not Path(path).is_file():
        return None  # no policy file: loading it says so
    calibration = load_calibration(path)
    if calibration is not None and any("ask_threshold" in r for r in calibration["configs"]):
        return None
    has = "no calibration" if calibration is None else "a calibration without ask thresholds"
    fix = f"ask4help calibrate --task {task_ref} --policy {path} --thresholds"
    if points is not None:
        raise Ask4HelpError(
            f"--threshold-points {points}: policy {path} has {has} ({calibration_path(path).name}), so no "
            f"thresholded points to sweep; run `{fix}` first, or leave out --threshold-points"
        )
    return f"policy {path} has {has}: the sweep adds no thresholded points between its configurations (`{fix}`)"


def load_sweep_inputs(
    task: Task, split: str, files: SweepFiles, cfg: SweepConfig, episodes: int | None
) -> tuple[SweepInputs, str]:
    """``(inputs, recorded agent path)`` of a sweep of ``task`` on ``split``: ``episodes`` of it (and
    of each deployment split), the policy with its calibration, and the ablation and budget policies."""
    frozen, agent_path = load_agent_or_default(task, files.agent, policy=files.policy)
    net, setup, _ = load_policy_or_default(task, files.policy, frozen)
    from ask4help.evaluation.calibration import load_calibration

    inputs = SweepInputs(
        problem=HelpProblem(task, setup, frozen),
        policy=net,
        episodes=split_episodes(task, split, episodes, cfg.seed),
        split=split,
        calibration=load_calibration(files.policy or default_policy_path(task), len(setup.rewards.fail_costs)),
    )
    for other in cfg.deploy_splits:
        inputs.deploy_episodes[other] = split_episodes(task, other, episodes, cfg.seed)
    if cfg.deploy_splits and inputs.calibration is None:
        raise Ask4HelpError(
            "--deploy-on measures the --max-help / --target-success rows, which need the policy's "
            "calibration: run ask4help calibrate first"
        )
    _load_ablations(inputs, files)
    if files.budget_policy is not None:
        inputs.budget_policy, inputs.budget_setup, _ = load_policy_or_default(task, files.budget_policy, frozen)
    return inputs, agent_path


def _load_ablations(inputs: SweepInputs, files: SweepFiles) -> None:
    """The ablation policies into ``inputs.ablations``: the predictor-reading one, then the others."""
    task, frozen = inputs.problem.task, inputs.problem.agent
    if files.predictor_policy is not None:
        from ask4help.help.success_predictor import load_success_predictor

        if files.success_predictor is None:
            raise Ask4HelpError("--predictor-policy needs --success-predictor FILE")
        pred = load_success_predictor(files.success_predictor, task.name, frozen.belief_size)
        net_p, setup_p, _ = load_policy_or_default(task, files.predictor_policy, frozen, pred)
        inputs.ablations.append(Ablation(describe_inputs(setup_p), net_p, setup_p, pred))
    for path in files.ablation_policies:
        net_a, setup_a, meta_a = load_policy_or_default(task, path, frozen)
        start = (meta_a.get("extra") or {}).get("init_from") or ""
        tuned = f", fine-tuned from {Path(start.removeprefix('shipped:')).stem}" if start else ""
        inputs.ablations.append(Ablation(describe_inputs(setup_a) + tuned, net_a, setup_a))
    labels = [a.label for a in inputs.ablations]
    if len(set(labels)) < len(labels):
        raise Ask4HelpError(f"two ablation policies read the same inputs ({', '.join(labels)}): give each once")


def sweep_meta(
    task_ref: str, inputs: SweepInputs, files: SweepFiles, cfg: SweepConfig, episodes: int | None, agent_path: str
) -> tuple[dict, dict]:
    """``(meta, run)``: what the sweep's report shows about it, and the whole run
    (:class:`ask4help.runs.SweepRun` as a dict, the task as given: ``task_ref``) for ``results.json``."""
    from ask4help.runs import SweepRun, run_to_dict

    task = inputs.problem.task
    run = SweepRun(
        task=task_ref,
        split=inputs.split,
        agent=agent_path,
        policy=record_path(files.policy or default_policy_path(task)),
        sweep=cfg,
        episodes=episodes,
        predictor_policy=record_path(files.predictor_policy),
        success_predictor=record_path(files.success_predictor),
        budget_policy=record_path(files.budget_policy),
        ablation_policies=tuple(record_path(p) for p in files.ablation_policies),
    )
    meta = {
        "task": task.name,
        "split": inputs.split,
        "agent": agent_path,
        "policy": run.policy,
        "episodes": len(inputs.episodes),
        "repeats": cfg.repeats,
        "seed": cfg.seed,
        "fail_costs": [round(c, 3) for c in inputs.problem.setup.rewards.fail_costs],
        "plot_metrics": list(task.report.plot_metrics),
    }
    return meta, run_to_dict(run)
