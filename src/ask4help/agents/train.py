"""Train a task's built-in agent with PPO on its ``train-agent`` split."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import gymnasium as gym

from ask4help.agents.registry import AGENT_KIND
from ask4help.config import ENGINES, from_dict, to_dict
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.rl.distributed import DistContext, cleanup, init_distributed, make_trainer
from ask4help.rl.ppo import PPOTrainer
from ask4help.rl.torch_helpers import seed_everything
from ask4help.runs import AgentRun, run_to_dict
from ask4help.shipped import record_path

TRAIN_SPLIT = "train-agent"


def make_vector_env(task, split: str, num_envs: int, engine: str = "reference") -> gym.vector.VectorEnv:
    """``num_envs`` envs of the task in one process, gymnasium SAME_STEP autoreset: its per-env envs
    in a ``SyncVectorEnv`` (``reference``), or its batched engine drawing the same episodes
    (``batched``, :class:`~ask4help.rl.engine_vector_env.EngineVectorEnv`; the same steps)."""
    if engine not in ENGINES:
        raise UnknownChoiceError("--engine", engine, ENGINES)
    if engine == "batched":
        from ask4help.rl.engine_vector_env import EngineVectorEnv

        probe = task.env(split)
        try:
            return EngineVectorEnv(task.batched_engine(split, num_envs), probe.observation_space, probe.action_space)
        finally:
            probe.close()
    fns = [lambda i=i: task.env(split, i) for i in range(num_envs)]
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def agent_trainer(
    task, out_dir: Path | None, run: AgentRun, command: str | None = None, ctx: DistContext | None = None
) -> PPOTrainer:
    """A (DD-)PPO trainer for the :class:`ask4help.runs.AgentRun` ``run`` of ``task`` (its task
    resolved by the caller): a fresh built-in agent of ``run.agent`` (or, with ``run.init_from``, one
    starting from the weights of an agent checkpoint of the task, e.g. a DAgger agent; a new
    optimizer, and the critic as that checkpoint has it), trained with ``run.ppo`` on the envs of
    ``run.engine`` (:func:`make_vector_env`); distributed when ``ctx`` is a process group. The run
    (``run.task``: how the task was named, default its name) is stored in every checkpoint and in
    config.json."""
    ppo, init_from, engine, ref = run.ppo, run.init_from, run.engine, run.task
    if task.agent is None:
        task.new_agent(None)  # the one-line error: this task has no built-in agent to train
    agent_cfg = from_dict(task.agent_config_class(), run.agent, "the run's agent config", field="run.agent")
    task.check_split(TRAIN_SPLIT)
    seed_everything(ppo.seed)
    probe = make_vector_env(task, TRAIN_SPLIT, 1)
    if init_from:
        from ask4help.agents.registry import load_agent
        from ask4help.shipped import resolve_recorded

        agent = load_agent(resolve_recorded(init_from), task, probe).requires_grad_(True).train()  # loaded frozen
        if to_dict(agent.cfg) != to_dict(agent_cfg):
            raise Ask4HelpError(f"--init-from {init_from}: its model config differs from this run's")
    else:
        agent = task.new_agent(probe, agent_cfg)
    probe.close()
    extra = {
        "train_split": TRAIN_SPLIT,
        "task_ref": ref or task.name,
        "run": run_to_dict(dataclasses.replace(run, task=ref or task.name, init_from=record_path(init_from))),
    }
    if dataclasses.is_dataclass(task.config):
        extra["task_config"] = dataclasses.asdict(task.config)
    meta = {
        "kind": AGENT_KIND,
        "task": task.name,
        "model_config": to_dict(agent_cfg),
        "command": command or " ".join(sys.argv),
        "extra": extra,
    }
    return make_trainer(
        ctx or init_distributed(),
        agent,
        lambda seed: make_vector_env(task, TRAIN_SPLIT, ppo.num_envs, engine),
        ppo,
        out_dir=out_dir,
        run_metadata=meta,
    )


def train_agent(
    run, task, out_dir: Path, resume: Path | None = None, progress: bool = True, command: str | None = None
) -> dict:
    """Train (or, with ``resume``, continue) the :class:`ask4help.runs.AgentRun` ``run`` of ``task``
    (its task resolved by the caller)."""
    if resume is not None and not Path(resume).exists():
        raise Ask4HelpError(f"--resume {resume}: no such run directory")
    ctx = init_distributed()
    # a resumed run takes its weights from its checkpoint; a new one may start from init_from's
    started = run if resume is None else dataclasses.replace(run, init_from="")
    trainer = agent_trainer(task, out_dir, started, command=command, ctx=ctx)
    try:
        if resume is not None:
            trainer.resume(resume)
        return trainer.train(progress=progress and ctx.is_main)
    finally:
        trainer.close()
        cleanup()
