"""Train the built-in agent with PPO on a task's ``train-agent`` scenes."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import gymnasium as gym
from ask4help.agents.registry import AGENT_KIND, build_agent
from ask4help.config import AgentConfig, to_dict
from ask4help.envs import make_task_env
from ask4help.envs.registry import task_config
from ask4help.errors import Ask4HelpError
from ask4help.rl.distributed import DistContext, cleanup, init_distributed, make_trainer
from ask4help.rl.ppo import PPOConfig, PPOTrainer, seed_everything

TRAIN_SPLIT = "train-agent"


def make_vector_env(task: str, split: str, num_envs: int, **env_kwargs) -> gym.vector.VectorEnv:
    """``num_envs`` task envs in one process, gymnasium SAME_STEP autoreset."""
    fns = [lambda: make_task_env(task, split, **env_kwargs) for _ in range(num_envs)]
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def agent_trainer(
    task: str,
    out_dir: Path | None,
    ppo: PPOConfig,
    agent_cfg: AgentConfig = AgentConfig(),
    command: str | None = None,
    ctx: DistContext | None = None,
) -> PPOTrainer:
    """A (DD-)PPO trainer for a fresh built-in agent; distributed when ``ctx`` is a process group."""
    task_cfg = task_config(task)  # validates the task name
    seed_everything(ppo.seed)
    probe = make_vector_env(task, TRAIN_SPLIT, 1)
    agent = build_agent(probe, agent_cfg)
    probe.close()
    meta = {
        "kind": AGENT_KIND,
        "task": task,
        "model_config": to_dict(agent_cfg),
        "command": command or " ".join(sys.argv),
        "extra": {"task_config": dataclasses.asdict(task_cfg), "train_split": TRAIN_SPLIT},
    }
    return make_trainer(
        ctx or init_distributed(),
        agent,
        lambda seed: make_vector_env(task, TRAIN_SPLIT, ppo.num_envs),
        ppo,
        out_dir=out_dir,
        run_metadata=meta,
    )


def train_agent(
    task: str, out_dir: Path, ppo: PPOConfig, resume: Path | None = None, progress: bool = True, command: str | None = None,
    agent_cfg: AgentConfig = AgentConfig(),
) -> dict:
    if resume is not None and not Path(resume).exists():
        raise Ask4HelpError(f"--resume {resume}: no such run directory")
    ctx = init_distributed()
    trainer = agent_trainer(task, out_dir, ppo, agent_cfg=agent_cfg, command=command, ctx=ctx)
    try:
        if resume is not None:
            trainer.resume(resume)
        return trainer.train(progress=progress and ctx.is_main)
    finally:
        trainer.close()
        cleanup()
