"""Training throughput (frames/s) of our recurrent PPO for the built-in agent, on the task's per-env
envs (``train-agent --engine reference``) and on its batched engine (``--engine batched``, the
default), against a stable-baselines3 PPO (MultiInputPolicy, non-recurrent: SB3 has no recurrent
PPO) on the same env and machine, measured in the same run. Needs `pip install stable-baselines3`
(`make bench` does). The batched row is measured twice, with the compiled masked GRU
(rl/gru_kernel.py, the default) and with the pure-torch one (ASK4HELP_GRU_KERNEL=python), and once
more with ``overlap`` (rl/overlap.py: the rollout in a forked process, so it uses a second core)."""

from __future__ import annotations

import platform
import time
from dataclasses import replace

import torch

from ask4help.agents.train import agent_trainer
from ask4help.cli.train_agent import AGENT_DEFAULTS
from ask4help.runs import AgentRun
from ask4help.tasks import get_task

STEPS = 16 * 64 * 12


def ours(engine: str, gru: str = "auto", overlap: bool = False) -> float:
    from ask4help.rl import gru_kernel

    with gru_kernel.use(gru):
        cfg = replace(AGENT_DEFAULTS, total_steps=STEPS, checkpoint_every=0, overlap=overlap)
        trainer = agent_trainer(get_task("objectnav"), None, AgentRun("objectnav", cfg, engine=engine))
        trainer.collect_rollout()  # warm the pose tables outside the timing
        t = time.perf_counter()
        trainer.train(progress=False)
        dt = time.perf_counter() - t
        trainer.close()
    return STEPS / dt


def sb3() -> float:
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    class FloatImage(gym.ObservationWrapper):  # uint8 7x7 would make SB3 pick NatureCNN (8x8 kernels)
        def __init__(self, env):
            super().__init__(env)
            spaces = dict(env.observation_space.spaces)
            spaces["image"] = gym.spaces.Box(0.0, 255.0, spaces["image"].shape, np.float32)
            self.observation_space = gym.spaces.Dict(spaces)

        def observation(self, obs):
            return {**obs, "image": obs["image"].astype(np.float32)}

    env = DummyVecEnv([lambda: FloatImage(get_task("objectnav").env("train-agent")) for _ in range(16)])
    model = PPO(
        "MultiInputPolicy", env, n_steps=64, batch_size=256, n_epochs=4, learning_rate=1e-3, device="cpu", seed=0
    )
    model.learn(1024)  # warm-up
    t = time.perf_counter()
    model.learn(STEPS)
    return STEPS / (time.perf_counter() - t)


def main():
    torch.set_num_threads(1)
    ref, fast, torch_gru, b = ours("reference"), ours("batched"), ours("batched", "python"), sb3()
    both = ours("batched", overlap=True)
    print(f"machine: {platform.processor() or platform.machine()}, 1 torch thread, {STEPS} frames each")
    print("| trainer | frames/s |\n|---|---|")
    print(
        f"| ask4help recurrent PPO (GRU agent, 16 envs, 4 epochs x 4 minibatches), --engine reference | {ref:,.0f} |"
    )
    print(f"| the same, --engine batched (the default) | {fast:,.0f} ({fast / ref:.2f}x) |")
    print(
        f"| the same, --engine batched, ASK4HELP_GRU_KERNEL=python (the pure-torch GRU) | {torch_gru:,.0f} "
        f"(compiled / pure-torch: {fast / torch_gru:.2f}x) |"
    )
    print(
        f"| the same, --engine batched --overlap (the rollout in a second process: 2 cores) | {both:,.0f} "
        f"({both / fast:.2f}x the default) |"
    )
    print(f"| stable-baselines3 PPO, MultiInputPolicy (MLP, no recurrence), same env and batch | {b:,.0f} |")
    print(f"| ratio ours (batched) / SB3 | {fast / b:.2f} |")


if __name__ == "__main__":
    main()
