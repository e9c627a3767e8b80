"""``ask4help train-agent``: train the built-in frozen agent with PPO on ``train-agent`` scenes.

A resumed run (``--resume DIR``) takes everything from the run's config.json (task, PPO config,
model config); a flag given with it must agree with the run or is refused.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer

from ask4help.cli import run_dirs
from ask4help.cli.app import app
from ask4help.cli.common import config_seed_option, engine_option, envs_option, progress_option, with_flags
from ask4help.config import AGENT_PPO as AGENT_DEFAULTS
from ask4help.config import DAggerConfig, to_dict

DAGGER_DEFAULTS = DAggerConfig()


def _dagger_default(value: int) -> str:
    """What a DAgger flag defaults to: the task's own, ``value`` for the built-in tasks (of ``DAggerConfig``)."""
    return f"the task's DAgger default, {value:,} for the built-in tasks but objectnav3d-tiny"


@app.command("train-agent")
def train_agent_cmd(
    task: str = run_dirs.run_task_option(),
    out: Path = run_dirs.out_option(),
    steps: int = run_dirs.steps_option(
        f" [default: {AGENT_DEFAULTS.total_steps:,}; --algo dagger: {_dagger_default(DAGGER_DEFAULTS.total_steps)}]."
    ),
    envs: int = envs_option(
        f"Parallel envs [default: {AGENT_DEFAULTS.num_envs}; --algo dagger: "
        f"{_dagger_default(DAGGER_DEFAULTS.num_envs)}]."
    ),
    seed: int = config_seed_option(AGENT_DEFAULTS.seed),
    checkpoint_every: int = run_dirs.checkpoint_every_option(
        f"{AGENT_DEFAULTS.checkpoint_every:,}; --algo dagger: the task's DAgger default"
    ),
    resume: Path = run_dirs.resume_option(),
    overwrite: bool = run_dirs.overwrite_option(),
    progress: bool = progress_option(),
    overlap: bool = run_dirs.overlap_option(
        "--algo ppo: collect the next rollout in a second process while the "
        "update trains on this one (both cores busy; the rollout acts with the "
        "weights one update old) [default: off; with --resume, the run's]."
    ),
    algo: str = typer.Option(
        "ppo",
        help="ppo (recurrent PPO on the task's reward) or dagger (imitation of "
        "the task's expert with DAgger; not resumable).",
    ),
    init_from: Path = run_dirs.init_from_option(
        "agent checkpoint's weights (of the same task, e.g. a DAgger agent to fine-tune with PPO) instead of a "
        "fresh agent; a new run."
    ),
    teacher_forcing_steps: int = typer.Option(
        None,
        min=0,
        help="--algo dagger: beta (the probability that the expert's action "
        "is executed) falls from 1 to --final-beta over these env "
        "steps; 0: it is --final-beta from the start [default: "
        f"{_dagger_default(DAGGER_DEFAULTS.teacher_forcing_steps)}].",
    ),
    teacher: str = typer.Option(
        None,
        help="--algo dagger: who labels the states: expert (the task's expert) or "
        "one of the task's own teachers (objectnav3d: search, which looks for "
        "the target before it walks to it) [default: the task's DAgger "
        "default].",
    ),
    replay_rollouts: int = typer.Option(
        None,
        min=1,
        max=64,
        help="--algo dagger: each update trains on the newest "
        "rollout and the ones before it, K in all (data "
        "aggregation) [default: the task's DAgger default, "
        f"{DAGGER_DEFAULTS.replay_rollouts}].",
    ),
    shift_pixels: int = typer.Option(
        None,
        min=0,
        max=32,
        help="--algo dagger: augmentation: each image frame of a "
        "minibatch moved by its own random offset of up to P "
        "pixels (DrQ's random shift); 0: none [default: the "
        "task's DAgger default, "
        f"{DAGGER_DEFAULTS.shift_pixels}].",
    ),
    engine: str = engine_option(
        "The envs to train on: batched (the task's batched engine) or reference "
        "(its envs one by one, in a SyncVectorEnv); the same steps and weights "
        "[default: batched where the task has an engine; with --resume, the run's].",
        default=None,
    ),
    final_beta: float = typer.Option(
        None,
        min=0.0,
        max=1.0,
        help="--algo dagger: beta falls to this, not 0, and stays "
        "there (the teacher keeps this share of the executed "
        "actions) [default: the task's DAgger default, "
        f"{DAGGER_DEFAULTS.final_beta:g}].",
    ),
) -> None:
    """Train the built-in agent (view CNN + GRU actor-critic) with recurrent PPO (or, with --algo dagger,
    by imitating the task's expert) on train-agent scenes."""
    from dataclasses import replace

    from ask4help.agents.train import train_agent
    from ask4help.cli.common import resolve_task
    from ask4help.config import ENGINES
    from ask4help.errors import Ask4HelpError, UnknownChoiceError
    from ask4help.runs import AgentRun
    from ask4help.shipped import record_path

    if algo not in ("ppo", "dagger"):
        raise Ask4HelpError(f"--algo {algo!r}: expected ppo or dagger")
    dagger_only = {
        "teacher_forcing_steps": teacher_forcing_steps,
        "teacher": teacher,
        "replay_rollouts": replay_rollouts,
        "shift_pixels": shift_pixels,
        "final_beta": final_beta,
    }
    if algo == "dagger" and overlap is not None:
        raise Ask4HelpError("--overlap is an --algo ppo option (DAgger collects and learns in one loop)")
    if engine is not None and engine not in ENGINES:
        raise UnknownChoiceError("--engine", engine, ENGINES)
    if algo == "dagger":
        if engine is not None:
            raise Ask4HelpError("--engine is an --algo ppo option (DAgger steps the task's envs)")
        if resume is not None:
            raise Ask4HelpError("--algo dagger runs are not resumable: start a new run with --out")
        _train_dagger(
            task or "objectnav",
            out,
            overwrite,
            progress,
            init_from,
            {
                "total_steps": steps,
                "num_envs": envs,
                "seed": seed,
                "checkpoint_every": checkpoint_every,
                **dagger_only,
            },
        )
        return
    for name, value in dagger_only.items():
        if value is not None:
            raise Ask4HelpError(f"--{name.replace('_', '-')} is an --algo dagger option")
    if init_from is not None and resume is not None:
        raise Ask4HelpError("--init-from starts a new run; --resume continues one: give one of them")
    run_dir = run_dirs.run_directory(out, resume, overwrite, "train-agent")
    if resume is None:
        task_obj = resolve_task(task or "objectnav")
        if engine is not None:
            task_obj.check_engine(engine)
        ppo = run_dirs.new_ppo_config(AGENT_DEFAULTS, steps, envs, seed, checkpoint_every)
        run = AgentRun(
            task=task or "objectnav",
            ppo=replace(ppo, overlap=True) if overlap else ppo,
            agent=to_dict(task_obj.agent_config_class()()),  # the task's own agent config, its defaults
            init_from=record_path(init_from),
            engine=engine or task_obj.default_engine,
        )
        command = run_dirs.command_line()
    else:  # the saved run, with its own command; a flag that differs is refused
        given = {
            flag: (path, shown, value)
            for flag, path, shown, value in (
                ("--engine", "engine", engine, engine),
                ("--overlap", "ppo.overlap", None if overlap is None else ("on" if overlap else "off"), overlap),
            )
            if shown is not None
        }
        run, meta = run_dirs.resumed_run(resume, AgentRun, task, steps, envs, seed, checkpoint_every, given)
        command = meta.get("command") or run_dirs.command_line()
    task_obj = resolve_task(run.task)  # validates the task (a name or module:attribute, recorded as given)
    lock = run_dirs.lock_run_directory(run_dir, resume is not None, overwrite)
    try:
        stats = train_agent(run, task_obj, run_dir, resume=resume, progress=progress, command=command)
    finally:
        if lock is not None:
            lock.release()
    if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
        typer.echo(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}))


def _train_dagger(
    task: str, out: Path | None, overwrite: bool, progress: bool, init_from: Path | None, given: dict
) -> None:
    """A DAgger run: the task's DAgger defaults with the ``DAggerConfig`` fields ``given`` (None: default)."""
    from ask4help.agents.dagger import DAggerConfig, check_dagger_task, train_agent_dagger
    from ask4help.cli.common import resolve_task

    task_obj = resolve_task(task)
    check_dagger_task(task_obj)
    if given["teacher"] is not None:
        task_obj.check_teacher(given["teacher"])  # an unknown one is refused before --out is touched
    run_dir = run_dirs.run_directory(out, None, overwrite, "train-agent")
    defaults = task_obj.agent.dagger or DAggerConfig()  # the task's own DAgger defaults, if it has them
    cfg = with_flags(defaults, **given)
    lock = run_dirs.lock_run_directory(run_dir, False, overwrite)
    try:
        stats = train_agent_dagger(
            task_obj,
            run_dir,
            cfg,
            command=run_dirs.command_line(),
            progress=progress,
            init_from=init_from,
            task_ref=task,
        )
    finally:
        if lock is not None:
            lock.release()
    typer.echo(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}))
