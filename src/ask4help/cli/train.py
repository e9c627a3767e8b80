"""``ask4help train``: train an Ask4Help policy for a frozen agent on ``train-ask`` scenes.

Runs data-parallel under torchrun (DD-PPO; see ``ask4help.rl.distributed``)::

    torchrun --nproc-per-node 2 -m ask4help train --task objectnav --out runs/ask4help

A resumed run (``--resume DIR``) takes everything from the run's config.json: task, rewards, loop,
policy, PPO config, the frozen agent (its recorded path, checked by weights checksum) and the
success predictor, and the engine it collects with (``--engine``). A flag given with ``--resume`` must agree
with the run, or it is refused.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, replace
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
    progress_option,
    success_predictor_option,
)
from ask4help.config import ENGINES, HelpLoopConfig, HelpPolicyConfig, TrainingEvalConfig
from ask4help.config import HELP_PPO as HELP_DEFAULTS
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.help.rewards import REWARD_MODES, reward_recipe

DEVICES = ("cpu", "cuda")
EVAL_DEFAULTS = TrainingEvalConfig()


def _resumed_file(resume: Path, recorded: str, given: Path | None, what: str, flag: str) -> Path:
    """The file a resumed run uses: the one given, else the one its config.json records."""
    from ask4help.shipped import resolve_recorded

    if given is not None:
        return given
    if not recorded:
        raise Ask4HelpError(f"--resume {resume}: config.json records no {what}; pass {flag} PATH")
    path = resolve_recorded(recorded)
    if ":" in recorded and not recorded.startswith("shipped:") and not path.exists():
        return path  # module:attribute, imported by the loader
    if not path.is_file():
        raise Ask4HelpError(
            f"--resume {resume}: the run's {what} {recorded} is not found; pass {flag} PATH "
            "(the one it was trained with)"
        )
    return path


def _check_checksum(resume: Path, recorded: str | None, module, what: str, flag: str) -> None:
    from ask4help.agents.base import weights_checksum

    found = weights_checksum(module)
    if recorded and recorded != found:
        raise Ask4HelpError(
            f"--resume {resume}: this {what} is not the run's (weights checksum "
            f"{found[:12]}..., the run's {recorded[:12]}...); pass the {flag} "
            "it was started with, or leave it out"
        )


@app.command("train")
def train_cmd(
    task: str = run_dirs.run_task_option(),
    agent: Path = agent_option(
        " [default: the one --init-from records, else the task's shipped one; with --resume, the run's]."
    ),
    out: Path = run_dirs.out_option(),
    reward_configs: str = typer.Option(
        None,
        help="graded: r_fail = -(1 + m_i), m_i log-spaced 0.02..100, "
        "30 configurations, one per episode, r_init_ask -1, r_step_ask "
        "-0.01; per-step: graded with r_init_ask 0, r_step_ask -0.1 "
        "(help charged per expert step; objectnav's recipe); "
        "paper: r_fail = -(i+1), "
        "i in 0..29; roomr: the paper's RoomR recipe, graded "
        "with r_init_ask -0.5, r_step_ask -0.02 and the env's own "
        "reward as a dense term; single: r_fail = -10 [default: "
        "the task's recipe (Task.ask_rewards), else graded].",
    ),
    scale_by_fail_cost: bool = typer.Option(
        None,
        help="Divide each episode's rewards by its configuration's fail "
        "cost (same optimal policies, one return range) [default: on "
        "for graded and roomr, off for paper and single].",
    ),
    r_init_ask: float = typer.Option(
        None,
        help="Reward of the first expert step of an episode (the cost of asking "
        "at all; <= 0) [default: the recipe's].",
    ),
    r_step_ask: float = typer.Option(
        None, help="Reward of every expert step (the cost of each step of help; <= 0) [default: the recipe's]."
    ),
    per_config_adv_norm: bool = typer.Option(
        None,
        help="Normalise PPO advantages per reward configuration "
        "(each weighs the same in the gradient) [default: off].",
    ),
    steps: int = run_dirs.steps_option(f" over all ranks [default: {HELP_DEFAULTS.total_steps:,}]."),
    envs: int = envs_option(f"Envs per rank [default: {HELP_DEFAULTS.num_envs}]."),
    seed: int = config_seed_option(HELP_DEFAULTS.seed),
    seq_len: int = typer.Option(
        None,
        min=1,
        help="Replay the rollout in the PPO update as chunks of this many steps, "
        "each from the recurrent state of the rollout, recomputed with "
        "the current weights before each epoch after the first (truncated "
        "back-propagation through time; must divide the rollout length, "
        f"{HELP_DEFAULTS.num_steps}) [default: "
        f"{HELP_DEFAULTS.seq_len or 'the whole rollout'}].",
    ),
    overlap: bool = run_dirs.overlap_option(
        "Collect the next rollout in a second process while the PPO update "
        "trains on this one: both cores busy, the rollout acting with the "
        "weights one update old (APPO's lag; the same run on resume); CPU only "
        f"[default: {'on' if HELP_DEFAULTS.overlap else 'off'} with --device cpu, "
        "off with cuda; with --resume, the run's]."
    ),
    checkpoint_every: int = run_dirs.checkpoint_every_option(f"{HELP_DEFAULTS.checkpoint_every:,}"),
    budget: int = typer.Option(
        None, min=1, max=100_000, help="Train under a help budget: the expert acts at most K steps per episode."
    ),
    success_predictor: Path = success_predictor_option(
        "Feed this frozen success predictor's probability as an input."
    ),
    time_inputs: bool = typer.Option(
        None, help="Feed the elapsed time (and, with --budget, the budget left) [default: on]."
    ),
    action_input: bool = typer.Option(None, help="Feed the action the agent proposes for this step [default: on]."),
    init_from: Path = run_dirs.init_from_option("Ask4Help policy's weights (fine-tuning; same inputs)."),
    resume: Path = run_dirs.resume_option(),
    overwrite: bool = run_dirs.overwrite_option(),
    engine: str = engine_option(
        "The help loop to collect with: batched (the task's batched engine, "
        "every env as arrays, exactly the reference loop's episodes, rewards and "
        "metrics) or reference (the task's envs one by one) [default: batched "
        "where the task offers it (objectnav, objectnav-tiny), else reference; "
        "with --resume, the run's].",
        default=None,
    ),
    feature_cache: bool = typer.Option(
        None,
        help="On the batched engine, look the frozen agent's encoder features up "
        "per observation (computed once per block of observations) "
        "instead of running its encoder every step: same features up to "
        "float rounding; --no-feature-cache gives the reference engine's "
        "bits [default: on; with --resume, the run's].",
    ),
    device: str = typer.Option(
        "cpu",
        help="Where the policy (and, on the batched engine, the frozen agent) runs: "
        "cpu or cuda (cuda:LOCAL_RANK under torchrun).",
    ),
    eval_every: int = typer.Option(
        None,
        min=0,
        help="Every N frames (and at the run's last update) measure the policy on --eval-episodes held-out "
        "calib episodes against Naive Helper, M x N and the hindsight oracle (measured once, at the start): "
        "the help each needs at 80 / 90 / 95% success and Ask4Help / oracle, as TensorBoard eval/* scalars, "
        "one console line and evaluations.json; the policy with the lowest help at 90% success so far is "
        "best.safetensors (best.json: its frame count) in the run directory; 0: off [default: 0; with "
        "--resume, the run's].",
    ),
    eval_episodes: int = episodes_option(
        f"Episodes of each --eval-every evaluation [default: {EVAL_DEFAULTS.episodes}; with --resume, the run's]."
    ),
    stop_on_plateau: int = typer.Option(
        None,
        min=1,
        help="End the run (checkpointed, with its model) after P --eval-every evaluations in a row that did not "
        "lower the help at 90% success by more than --plateau-min-delta; the reason is printed and recorded in "
        "evaluations.json [default: never; with --resume, the run's].",
    ),
    plateau_min_delta: float = typer.Option(
        None,
        help="The least fall of the help at 90% success (an expert proportion) that counts as improving, "
        f"for --stop-on-plateau [default: {EVAL_DEFAULTS.min_delta:g}; with --resume, the run's].",
    ),
    progress: bool = progress_option(),
) -> None:
    """Train the Ask4Help policy (DD-PPO under torchrun) on train-ask scenes; the agent stays frozen."""
    from ask4help.cli.common import resolve_task
    from ask4help.evaluation.eval_callback import META_KEY, eval_config
    from ask4help.runs import HelpRun

    if reward_configs is not None and reward_configs not in REWARD_MODES:
        raise UnknownChoiceError("--reward-configs", reward_configs, REWARD_MODES)
    if init_from is not None and resume is not None:
        raise Ask4HelpError("--init-from starts a new run; --resume continues one: give one of them")
    if engine is not None and engine not in ENGINES:
        raise UnknownChoiceError("--engine", engine, ENGINES)
    _check_device(device)
    if overlap and device != "cpu":
        raise Ask4HelpError(
            f"--overlap forks a CPU rollout process; --device {device} puts the policy elsewhere: "
            "leave one of them out"
        )
    for flag, value in (("--r-init-ask", r_init_ask), ("--r-step-ask", r_step_ask)):
        if value is not None and not (math.isfinite(value) and value <= 0.0):
            raise Ask4HelpError(f"{flag} is a cost: a finite number <= 0, got {value}")
    if seq_len is not None and resume is None:  # before any directory is made
        replace(HELP_DEFAULTS, seq_len=seq_len).validate()
    if resume is None:
        evaluation = eval_config(eval_every, eval_episodes, stop_on_plateau, plateau_min_delta)
    run_dir = run_dirs.run_directory(out, resume, overwrite, "train")
    saved = meta = None
    if resume is not None:  # the saved run; a flag that says otherwise is refused
        given = {
            flag: (path, shown, value)
            for flag, path, shown, value in (
                (
                    "--reward-configs",
                    "setup.rewards.fail_costs",
                    reward_configs,
                    None if reward_configs is None else reward_recipe(reward_configs, None).fail_costs,
                ),
                ("--scale-by-fail-cost", "setup.rewards.scale_by_fail_cost", scale_by_fail_cost, scale_by_fail_cost),
                ("--r-init-ask", "setup.rewards.r_init_ask", r_init_ask, r_init_ask),
                ("--r-step-ask", "setup.rewards.r_step_ask", r_step_ask, r_step_ask),
                ("--budget", "setup.loop.budget", budget, budget),
                ("--time-inputs", "setup.loop.progress_obs", time_inputs, time_inputs),
                ("--action-input", "setup.loop.action_obs", action_input, action_input),
                (
                    "--per-config-adv-norm",
                    "ppo.adv_norm_key",
                    per_config_adv_norm,
                    "reward_config" if per_config_adv_norm else None,
                ),
                ("--engine", "engine", engine, engine),
                ("--seq-len", "ppo.seq_len", seq_len, seq_len),
                ("--overlap", "ppo.overlap", None if overlap is None else ("on" if overlap else "off"), overlap),
                (
                    "--feature-cache",
                    "feature_cache",
                    None if feature_cache is None else ("on" if feature_cache else "off"),
                    feature_cache,
                ),
            )
            if shown is not None
        }
        saved, meta = run_dirs.resumed_run(resume, HelpRun, task, steps, envs, seed, checkpoint_every, given)
        recorded = (meta.get("extra") or {}).get(META_KEY)
        evaluation = eval_config(eval_every, eval_episodes, stop_on_plateau, plateau_min_delta, recorded, resume)
        if reward_configs is not None:  # the recipe also names ask costs (per-step and graded share fail costs)
            implied = reward_recipe(reward_configs, None, None, r_init_ask, r_step_ask)
            had = saved.setup.rewards
            if (implied.r_init_ask, implied.r_step_ask) != (had.r_init_ask, had.r_step_ask):
                raise Ask4HelpError(
                    f"--resume {resume}: the run was started otherwise: --reward-configs "
                    f"{reward_configs} (r_init_ask {implied.r_init_ask:g}, r_step_ask "
                    f"{implied.r_step_ask:g}; the run's: {had.r_init_ask:g}, {had.r_step_ask:g}); "
                    "leave it out to continue the run as it was started"
                )
        task = saved.task
    task = task or "objectnav"
    task_obj = resolve_task(task)  # validates the task (a name or module:attribute, recorded as given)
    if engine is not None:
        task_obj.check_engine(engine)
    # the run directory is checked and locked before anything is loaded or trained
    lock = run_dirs.lock_run_directory(run_dir, resume is not None, overwrite)
    try:
        if saved is None:
            ppo = run_dirs.new_ppo_config(HELP_DEFAULTS, steps, envs, seed, checkpoint_every)
            if seq_len is not None:
                ppo = replace(ppo, seq_len=seq_len)
            if overlap is not None or device != "cpu":  # the default overlaps on CPU only
                ppo = replace(ppo, overlap=bool(overlap))
            flags = _NewRunFlags(
                reward_configs=reward_configs,
                scale_by_fail_cost=scale_by_fail_cost,
                r_init_ask=r_init_ask,
                r_step_ask=r_step_ask,
                per_config_adv_norm=per_config_adv_norm,
                budget=budget,
                success_predictor=success_predictor,
                time_inputs=time_inputs,
                action_input=action_input,
                init_from=init_from,
                engine=engine,
                feature_cache=feature_cache,
            )
            run, frozen, predictor = _new_run(task, agent, ppo, flags)
            command = run_dirs.command_line()
        else:
            run, frozen, predictor = _resumed_inputs(resume, saved, agent, success_predictor)
            command = meta.get("command") or run_dirs.command_line()
        from ask4help.help.problem import HelpProblem

        # training draws the agent's actions from one generator for the batch (episode keys are for evaluation)
        problem = HelpProblem(task_obj, run.setup, frozen, success_predictor=predictor, agent_noise="batch")
        stats = _train(problem, run, run_dir, resume, command, progress, device, evaluation)
    finally:
        if lock is not None:
            lock.release()
    if os.environ.get("RANK", "0") == "0":
        typer.echo(
            json.dumps(
                {
                    k: round(v, 4) if isinstance(v, float) else v
                    for k, v in stats.items()
                    if not k.startswith("episode/config_")
                }
            )
        )


def _check_device(device: str) -> None:
    """``cpu`` or ``cuda`` (one-line error otherwise, and for cuda on a machine without CUDA)."""
    import torch

    if device not in DEVICES:
        raise UnknownChoiceError("--device", device, DEVICES)
    if device == "cuda" and not torch.cuda.is_available():
        raise Ask4HelpError(
            "--device cuda: CUDA is not available here (torch.cuda.is_available() is False; "
            f"this torch is {torch.__version__}); use --device cpu"
        )


@dataclass(frozen=True)
class _NewRunFlags:
    """The flags of ``train`` that shape a new run (None: the task's or the recipe's default)."""

    reward_configs: str | None = None
    scale_by_fail_cost: bool | None = None
    r_init_ask: float | None = None
    r_step_ask: float | None = None
    per_config_adv_norm: bool | None = None
    budget: int | None = None
    success_predictor: Path | None = None
    time_inputs: bool | None = None
    action_input: bool | None = None
    init_from: Path | None = None
    engine: str | None = None
    feature_cache: bool | None = None


def _new_run(task, agent, ppo, flags: _NewRunFlags):
    """``(HelpRun, frozen agent, success predictor)`` for a new run, from its flags."""
    from ask4help.agents.base import weights_checksum
    from ask4help.cli.common import resolve_task
    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.success_predictor import load_success_predictor
    from ask4help.help.train import HelpSetup
    from ask4help.runs import HelpRun
    from ask4help.shipped import record_path

    task_obj = resolve_task(task)
    name = task_obj.name
    if flags.per_config_adv_norm:
        ppo = replace(ppo, adv_norm_key="reward_config")
    frozen, agent_path = load_agent_or_default(task_obj, agent, policy=flags.init_from)  # its agent by default
    predictor = None
    if flags.success_predictor is not None:
        predictor = load_success_predictor(flags.success_predictor, name, frozen.belief_size)
    rewards = reward_recipe(
        flags.reward_configs, flags.scale_by_fail_cost, task_obj, flags.r_init_ask, flags.r_step_ask
    )
    setup = HelpSetup(
        task=name,
        rewards=rewards,
        loop=HelpLoopConfig(
            budget=flags.budget,
            progress_obs=True if flags.time_inputs is None else flags.time_inputs,
            action_obs=True if flags.action_input is None else flags.action_input,
        ),
        policy=replace(HelpPolicyConfig(), success_prob_repeat=48 if predictor is not None else 0),
    )
    run = HelpRun(
        task=task,
        ppo=ppo,
        setup=setup,
        agent=agent_path,
        agent_checksum=weights_checksum(frozen),
        success_predictor=record_path(flags.success_predictor),
        success_predictor_checksum=None if predictor is None else weights_checksum(predictor),
        init_from=record_path(flags.init_from),
        engine=flags.engine or task_obj.default_engine,
        feature_cache=True if flags.feature_cache is None else flags.feature_cache,
    )
    return run, frozen, predictor


def _resumed_inputs(resume: Path, run, agent: Path | None, success_predictor: Path | None):
    """``(run, frozen agent, success predictor)`` of a resumed run: the files it records (or the
    ones given), checked by weights checksum."""
    from ask4help.cli.common import resolve_task
    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.success_predictor import load_success_predictor

    agent_file = _resumed_file(resume, run.agent, agent, "frozen agent", "--agent")
    task_obj = resolve_task(run.task)
    frozen, _ = load_agent_or_default(task_obj, agent_file)
    _check_checksum(resume, run.agent_checksum, frozen, "agent", "--agent")
    predictor = None
    if run.setup.policy.success_prob_repeat > 0:
        sp_file = _resumed_file(
            resume, run.success_predictor, success_predictor, "success predictor", "--success-predictor"
        )
        predictor = load_success_predictor(sp_file, task_obj.name, frozen.belief_size)
        _check_checksum(resume, run.success_predictor_checksum, predictor, "success predictor", "--success-predictor")
    elif success_predictor is not None:
        raise Ask4HelpError(f"--resume {resume}: the run reads no success predictor; leave out --success-predictor")
    return run, frozen, predictor


def _train(
    problem, run, run_dir: Path, resume: Path | None, command: str, progress: bool, device: str, evaluation
) -> dict:
    from ask4help.evaluation.eval_callback import eval_callbacks
    from ask4help.help.train import TrainedFrom, help_policy_trainer
    from ask4help.rl.distributed import cleanup, init_distributed, make_trainer

    ctx = init_distributed(device="cpu" if device == "cpu" else None)  # cuda: cuda:LOCAL_RANK
    try:
        files = TrainedFrom(
            agent=run.agent,
            success_predictor=run.success_predictor,
            init_from=run.init_from or None,
            command=command,
            task_ref=run.task,
        )
        trainer = help_policy_trainer(
            replace(problem, device=str(ctx.device)),
            run.ppo,
            run_dir,
            files,
            trainer_factory=lambda *a, **k: make_trainer(ctx, *a, **k),
            run=run,
            engine=run.engine,
            feature_cache=run.feature_cache,
        )
        try:
            callbacks = eval_callbacks(trainer, problem, evaluation)
            if resume is not None:
                trainer.resume(resume)
            stats = trainer.train(progress=progress and ctx.is_main, callbacks=callbacks)
        finally:
            trainer.close()
    finally:
        cleanup()
    return stats
