"""``ask4help improve``: the agent learns from the help it gets, round after round
(:mod:`ask4help.improve`)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import typer

from ask4help.cli import run_dirs
from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_option,
    config_seed_option,
    engine_option,
    envs_option,
    episodes_option,
    fraction_option,
    oracle_option,
    path_option,
    policy_option,
    progress_option,
    success_predictor_option,
    thresholds_option,
    workers_option,
)
from ask4help.config import FinetuneConfig, ImproveConfig
from ask4help.errors import Ask4HelpError, UnknownChoiceError

D, FT = ImproveConfig(), FinetuneConfig()
ASKERS = ("ask4help", "nh")
ASKER_INITS = ("warm", "fresh")


# the flags that set a field of ImproveConfig / FinetuneConfig of the same name (None: not given)
IMPROVE_FLAGS = (
    "rounds", "episodes_per_round", "target_success", "max_help", "confidence", "deploy_split", "asker",
    "asker_steps", "asker_init", "asker_overlap", "asker_candidates", "calibration_episodes", "measure_episodes",
    "oracle", "engine", "envs", "seed",
)  # fmt: skip
FINETUNE_FLAGS = ("epochs", "lr", "kl_weight", "pre_request_window", "aggregate", "freeze_encoder")


def _config(improve: dict, finetune: dict) -> ImproveConfig:
    cfg = replace(D, finetune=replace(FT, **finetune), **improve)
    if cfg.max_help is not None and "target_success" not in improve:
        cfg = replace(cfg, target_success=None)
    return cfg


def _resumed(resume: Path, improve: dict, finetune: dict, task: str | None):
    """The saved run, with ``--rounds`` (the one setting that may change); any other flag that
    differs from the run is refused in one line."""
    from ask4help.improve.run import load_run

    cfg, zero = load_run(resume)
    differing = [
        f"--{k.replace('_', '-')} {v} (the run's: {getattr(cfg, k)})"
        for k, v in improve.items()
        if k != "rounds" and getattr(cfg, k) != v
    ]
    differing += [
        f"--{k.replace('_', '-')} {v} (the run's: {getattr(cfg.finetune, k)})"
        for k, v in finetune.items()
        if getattr(cfg.finetune, k) != v
    ]
    if task is not None and task != zero.task:
        differing.append(f"--task {task} (the run's: {zero.task})")
    if differing:
        raise Ask4HelpError(
            f"--resume {resume}: the run was started otherwise: {'; '.join(differing)}; leave these flags out"
        )
    if "rounds" in improve:
        cfg = replace(cfg, rounds=improve["rounds"])
    return cfg, zero


@app.command("improve")
def improve_cmd(
    task: str = run_dirs.run_task_option(),
    agent: Path = agent_option(" Round 0's [default: the policy's, else the task's shipped one]."),
    policy: Path = policy_option(
        "Round 0's Ask4Help policy [default: the task's shipped one; none shipped: round 0 trains one]."
    ),
    success_predictor: Path = success_predictor_option(
        "The success predictor round 0's policy reads, for a policy trained with one; each round re-fits it "
        "for its agent (the same recipe, on train-ask episodes) before re-fitting the asker."
    ),
    from_trials: Path = path_option(
        "Round 1 learns from the people's help in these trials (an ask4help human serve --db file, on a "
        "training split, with round 0's agent) instead of a deployment."
    ),
    out: Path = run_dirs.out_option(),
    resume: Path = run_dirs.resume_option(),
    rounds: int = typer.Option(
        None, min=1, max=100, help=f"Rounds after round 0 [default: {D.rounds}; may grow on --resume]."
    ),
    episodes_per_round: int = episodes_option(
        f"Deployed episodes per round [default: {D.episodes_per_round}].", max=100_000
    ),
    target_success: float = fraction_option(
        f"Deploy each round at the least help whose calibrated success bound reaches S [default: {D.target_success}]."
    ),
    max_help: float = fraction_option(
        "Deploy each round at the most success whose calibrated help bound stays under F "
        "(instead of --target-success)."
    ),
    confidence: float = typer.Option(
        None, min=0.5, max=0.9999, help=f"Confidence of the deployment rule's bound [default: {D.confidence}]."
    ),
    deploy_split: str = typer.Option(
        None, help=f"The training split deployments come from (never calib, val or test) [default: {D.deploy_split}]."
    ),
    asker: str = typer.Option(
        None,
        help="Who asks in deployment: ask4help (the round's policy at its pick) or nh (Naive Helper "
        "with p = the help of the round's pick on val: the baseline loop) [default: ask4help].",
    ),
    asker_steps: int = typer.Option(
        None, min=1, help=f"PPO frames of each round's asker re-fit [default: {D.asker_steps:,}]."
    ),
    asker_init: str = typer.Option(
        None,
        help="Where each round's asker re-fit starts: warm (the previous round's policy) or fresh (new "
        f"weights, the previous policy's recipe) [default: {D.asker_init}].",
    ),
    asker_overlap: bool = typer.Option(
        None,
        "--asker-overlap/--no-asker-overlap",
        help="Each asker re-fit collects its next rollout while it updates on this one (as train on CPU: "
        "faster, one update of policy lag); off: every rollout from the policy being updated (as train "
        f"--no-overlap) [default: {'on' if D.asker_overlap else 'off'}].",
    ),
    asker_candidates: int = typer.Option(
        None,
        min=1,
        max=100,
        help="Asker re-fits per round (round 1 on), each with its own seed and calibrated on calib; the round "
        "keeps the one whose calibration needs the least help for --target-success (the most success within "
        f"--max-help) [default: {D.asker_candidates}].",
    ),
    calibration_episodes: int = episodes_option(
        f"Calib episodes of each round's calibration [default: {D.calibration_episodes}].", max=100_000
    ),
    measure_episodes: int = episodes_option(
        "Val and test episodes each round is measured on [default: every one].", max=100_000
    ),
    oracle: bool = oracle_option("Trace the hindsight oracle on test each round [default: on].", default=None),
    epochs: int = typer.Option(
        None, min=1, max=1000, help=f"Fine-tuning epochs over the data [default: {FT.epochs}]."
    ),
    lr: float = typer.Option(None, min=1e-7, max=1.0, help=f"Fine-tuning learning rate [default: {FT.lr:g}]."),
    kl_weight: float = typer.Option(
        None,
        min=0.0,
        help=f"Weight of the KL term to the previous agent on its own steps [default: {FT.kl_weight:g}].",
    ),
    pre_request_window: int = typer.Option(
        None,
        min=0,
        help=f"Agent steps before each request left out of the KL term [default: {FT.pre_request_window}].",
    ),
    aggregate: bool = typer.Option(
        None, help="Fine-tune on every round's data so far (else on the round's own) [default: on]."
    ),
    freeze_encoder: bool = typer.Option(
        None, help="Fine-tune only the recurrent core and the actor (built-in agents) [default: off]."
    ),
    engine: str = engine_option(
        "The help loop of the calibrations and measurements: auto, batched, reference or cached (as in "
        "calibrate; deployments record on auto) [default: auto].",
        default=None,
    ),
    envs: int = envs_option(f"Envs of each help loop [default: {D.envs}]."),
    seed: int = config_seed_option(D.seed),
    thresholds: bool = thresholds_option(
        "Calibrate and measure each configuration at the ask thresholds too (as calibrate --thresholds) "
        "[default: on].",
        default=None,
    ),
    workers: int = workers_option("Processes calibrating and measuring each round (the same numbers as 1)."),
    progress: bool = progress_option(" over the rounds' phases (on stderr)."),
) -> None:
    """Rounds of deploy -> record -> fine-tune the agent on the help -> re-fit and re-calibrate the
    asker -> measure on val and test; writes rounds.json, report.md and help_over_rounds.png."""
    from ask4help.cli.common import resolve_task
    from ask4help.evaluation.evaluate import EVAL_ENGINES
    from ask4help.improve.run import Hooks, RoundZero, check_config, check_round_zero_predictor, run_improve
    from ask4help.shipped import record_path

    if engine is not None and engine not in EVAL_ENGINES:
        raise UnknownChoiceError("--engine", engine, EVAL_ENGINES)
    if asker is not None and asker not in ASKERS:
        raise UnknownChoiceError("--asker", asker, ASKERS)
    if asker_init is not None and asker_init not in ASKER_INITS:
        raise UnknownChoiceError("--asker-init", asker_init, ASKER_INITS)
    if target_success is not None and max_help is not None:
        raise Ask4HelpError("give one of --target-success and --max-help, not both")
    given = locals()
    improve = {k: given[k] for k in IMPROVE_FLAGS if given[k] is not None}
    if thresholds is not None:
        improve["thresholds"] = D.thresholds if thresholds else ()
    finetune = {k: given[k] for k in FINETUNE_FLAGS if given[k] is not None}
    run_dir = run_dirs.run_directory(out, resume, False, "improve")
    if resume is not None:
        if any(v is not None for v in (agent, policy, from_trials, success_predictor)):
            raise Ask4HelpError(
                f"--resume {resume}: round 0's --agent, --policy, --success-predictor and --from-trials are the "
                "run's; leave them out"
            )
        cfg, zero = _resumed(resume, improve, finetune, task)
    else:
        task_obj = resolve_task(task or "objectnav")
        if "deploy_split" not in improve and D.deploy_split not in task_obj.splits:
            improve["deploy_split"] = "train-ask"  # a task without the agent's own training split
        cfg = _config(improve, finetune)
        if from_trials is not None and not Path(from_trials).is_file():
            raise Ask4HelpError(f"--from-trials {from_trials}: no such file")
        zero = RoundZero(
            task=task or "objectnav",
            agent=record_path(agent),
            policy=record_path(policy),
            from_trials=record_path(from_trials),
            success_predictor=record_path(success_predictor),
        )
    task_obj = resolve_task(zero.task)
    check_config(task_obj, cfg)  # before the directory is made
    check_round_zero_predictor(task_obj, zero)
    if zero.from_trials and resume is None:
        from ask4help.improve.trials import check_trials

        check_trials(task_obj, zero.from_trials)
    lock = run_dirs.lock_run_directory(run_dir, resume is not None, False)
    try:
        if resume is not None:
            from ask4help.improve.phases import write_json
            from ask4help.improve.run import RUN_FILE, _run_record, check_finished

            for r in range(cfg.rounds + 1):  # a changed file of a finished round is refused before any work
                check_finished(run_dir, r)

            saved = json.loads((run_dir / RUN_FILE).read_text())  # read by load_run above: valid
            record = _run_record(cfg, zero, saved.get("command", ""))  # the command that started the run
            record["resumes"] = [*saved.get("resumes", []), run_dirs.command_line()]
            write_json(run_dir / RUN_FILE, record)  # --rounds may grow
        with _PhaseBar(cfg, progress) as bar:
            hooks = Hooks(phase=bar, workers=workers)
            rows = run_improve(task_obj, cfg, zero, run_dir, resume is not None, run_dirs.command_line(), hooks)
    finally:
        if lock is not None:
            lock.release()
    last = rows[-1]
    typer.echo(
        f"round {last['round']}: agent alone {100 * last['agent_success_test']:.1f}% on test; "
        f"{last['labels']:,} expert labels; report: {run_dir / 'report.md'}"
    )


class _PhaseBar:
    """One rich progress bar over every phase of every round (on stderr)."""

    def __init__(self, cfg: ImproveConfig, enabled: bool):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from ask4help.improve.phases import PHASES

        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        self.bar = Progress(*columns, console=Console(stderr=True), disable=not enabled)
        self.task = self.bar.add_task("improve", total=2 + cfg.rounds * len(PHASES))
        self.started = False

    def __call__(self, r: int, name: str) -> None:
        if self.started:
            self.bar.advance(self.task, 1)
        self.started = True
        self.bar.update(self.task, description=f"round {r}: {name}")

    def __enter__(self):
        self.bar.start()
        return self

    def __exit__(self, *exc):
        self.bar.stop()


__all__ = ["improve_cmd"]
