"""`ask4help train` end to end on the batched engine against the reference engine, in the same run,
and where the batched path's time goes.

1. End to end: the real command (`ask4help train --task objectnav`, its defaults, shipped agent),
   as a subprocess, once per engine; wall-clock frames/s with start-up included, and the
   trainer's own frames/s (`perf/fps`, the training loop alone).
2. Breakdown: one trainer per engine at the default settings, timers around the engine step, the
   frozen agent's forward (+ its action draw), the rest of the help loop, the policy's rollout
   forwards and buffer writes, and the PPO update.

Run from the repository root or benchmarks/: `python benchmarks/bench_help_train.py` (TASK=NAME for
another task than objectnav, e.g. rearrangement; FRAMES=N to change the end-to-end length; REPEATS=N;
BREAKDOWN=0 to skip part 2; ENVS=N adds a batched row with --envs N; BEFORE=DIR adds a row for the
code in DIR/src, e.g. `git archive` of the commit before the batched loop, run with this venv;
SB3=1 adds stable-baselines3's PPO on the same help env, below; SEQ_LEN=L adds `--seq-len L` to the
ENVS row and gives the breakdown's batched columns chunked replay; NOCACHE=1 adds a batched row with
`--no-feature-cache`; KERNEL=1 adds a batched row and breakdown columns with
ASK4HELP_GRU_KERNEL=python, the pure-torch masked GRU instead of the compiled one of
`rl/gru_kernel.py`; every row above runs `--no-overlap`, one process; OVERLAP=1 adds rows with
`--overlap`, the default since 2026-12-18, the rollout in a second process, at 16 envs and, with
ENVS, at ENVS). Pin it with `taskset -c 1` to measure one core (not with OVERLAP=1, whose point is
the second core).

3. The reference a new user would reach for (SB3=1, in the same run): stable-baselines3's PPO
   (``MultiInputPolicy``: an MLP, no recurrence; 16 ``DummyVecEnv`` envs, rollout 64, batch 256,
   4 epochs, the issue's settings) on our help env, each of its envs a one-env help loop (the
   shipped frozen agent, the task's expert, the default reward configurations) seen through a
   plain ``gymnasium.Env``; wall-clock frames/s with start-up included, as for ours.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

FRAMES = int(os.environ.get("FRAMES", 16 * 64 * 24))  # 24 updates of the default 16 envs x 64 steps
# every measurement is repeated, the commands interleaved, and the median kept: on a shared machine one
# run can be 20% off
REPEATS = int(os.environ.get("REPEATS", 3))
TASK = os.environ.get("TASK", "objectnav")
SEQ_LEN = int(os.environ["SEQ_LEN"]) if os.environ.get("SEQ_LEN") else None


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model}, nproc {os.cpu_count()}, {cores} core(s) available to this process, {platform.python_version()}"


def end_to_end(
    flags: list[str], frames: int, src: str | None = None, extra_env: dict[str, str] | None = None
) -> tuple[float, float]:
    """(frames/s wall-clock with start-up, the trainer's perf/fps) of `ask4help train FLAGS` (with the
    code in ``src`` first on the path when given, and ``extra_env`` in its environment)."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", **(extra_env or {}))
    if src is not None:
        env["PYTHONPATH"] = src
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "ask4help",
            "train",
            "--task",
            TASK,
            "--out",
            f"{tmp}/run",
            "--steps",
            str(frames),
            "--checkpoint-every",
            "0",
            "--no-progress",
            *flags,
        ]
        t = time.perf_counter()
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    return stats["global_step"] / wall, stats["perf/fps"]


class Timer:
    def __init__(self):
        self.total: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.total[name] = self.total.get(name, 0.0) + time.perf_counter() - t

        return timed


def breakdown(
    engine: str,
    num_envs: int,
    updates: int = 8,
    seq_len: int | None = None,
    feature_cache: bool = True,
    gru: str = "auto",
) -> dict[str, float]:
    """Seconds per 1,000 frames in each part of a training iteration (default settings but ``num_envs``
    and ``seq_len``; the batched engine with the agent's feature cache, as `ask4help train` runs it,
    unless ``feature_cache`` is False; ``gru``: the masked GRU's mode, rl/gru_kernel.py)."""

    from ask4help.rl import gru_kernel

    with gru_kernel.use(gru):
        return _breakdown(engine, num_envs, updates, seq_len, feature_cache)


def _breakdown(engine, num_envs, updates, seq_len, feature_cache):
    import torch

    from ask4help.config import HELP_PPO
    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.tasks import get_task

    torch.set_num_threads(1)
    agent, _ = load_agent_or_default(get_task(TASK), None)
    cfg = replace(HELP_PPO, checkpoint_every=0, num_envs=num_envs, seq_len=seq_len)
    from ask4help.help.problem import HelpProblem

    tr = help_policy_trainer(
        HelpProblem(get_task(TASK), HelpSetup(task=TASK), agent),
        cfg,
        None,
        engine=engine,
        feature_cache=feature_cache and engine == "batched",
    )
    tr.ppo_update(tr.collect_rollout())  # warm-up (pose tables, allocations)
    timer = Timer()
    loop = tr.envs
    if getattr(loop, "feature_cache", None) is not None:  # a long run's table: every block filled
        loop.feature_cache.features(np.arange(loop.feature_cache.num_ids))
    if engine == "batched":
        loop.engine.step = timer.wrap("task engine step (+ expert)", loop.engine.step)
        loop.engine.expert_actions = timer.wrap("task engine step (+ expert)", loop.engine.expert_actions)
    else:
        for env in loop.envs:
            env.step = timer.wrap("task engine step (+ expert)", env.step)
            env.reset = timer.wrap("task engine step (+ expert)", env.reset)
        loop.expert.act = timer.wrap("task engine step (+ expert)", loop.expert.act)
    loop._read_observations = timer.wrap("frozen agent forward + action draw", loop._read_observations)
    loop.step = timer.wrap("help loop step", loop.step)
    tr.collect_rollout = timer.wrap("rollout", tr.collect_rollout)
    tr.ppo_update = timer.wrap("PPO update", tr.ppo_update)
    for _ in range(updates):
        tr.ppo_update(tr.collect_rollout())
    tr.close()
    k = updates * cfg.num_envs * cfg.num_steps / 1000
    t = {name: v / k for name, v in timer.total.items()}
    engine_s = t["task engine step (+ expert)"]
    agent_s = t["frozen agent forward + action draw"]
    return {
        "task engine step (+ expert)": engine_s,
        "frozen agent forward + action draw": agent_s,
        "help loop bookkeeping (rewards, metrics, infos)": t["help loop step"] - engine_s - agent_s,
        "policy forward + action + buffers (rollout rest)": t["rollout"] - t["help loop step"],
        "PPO update": t["PPO update"],
        "total": t["rollout"] + t["PPO update"],
    }


def sb3_help(frames: int) -> float:
    """Frames/s (wall-clock, construction included) of stable-baselines3 PPO on 16 one-env help loops."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.problem import HelpProblem
    from ask4help.help.train import HelpSetup, make_help_env
    from ask4help.tasks import get_task

    torch.set_num_threads(1)
    t = time.perf_counter()
    agent, _ = load_agent_or_default(get_task(TASK), None)
    setup = HelpSetup(task=TASK)

    class OneHelpEnv(gym.Env):  # a one-env help loop as the single env SB3 expects
        def __init__(self, seed: int):
            self.loop = make_help_env(HelpProblem(get_task(TASK), setup, agent), "train-ask", 1)
            self.observation_space, self.action_space = (
                self.loop.single_observation_space,
                self.loop.single_action_space,
            )
            self.seed0 = seed

        def reset(self, *, seed=None, options=None):
            obs, _ = self.loop.reset(seed=self.seed0 if seed is None else seed)
            self.seed0 = None
            return {k: v[0] for k, v in obs.items()}, {}

        def step(self, action):
            obs, r, term, trunc, _ = self.loop.step(np.array([int(action)]))
            return {k: v[0] for k, v in obs.items()}, float(r[0]), bool(term[0]), bool(trunc[0]), {}

    venv = DummyVecEnv([lambda i=i: OneHelpEnv(i) for i in range(16)])
    model = PPO("MultiInputPolicy", venv, n_steps=64, batch_size=256, n_epochs=4, device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=frames)
    return model.num_timesteps / (time.perf_counter() - t)


def main() -> None:
    print(f"machine: {machine()}; 1 torch thread per process")
    print(
        f"\n`ask4help train --task {TASK}` (its defaults), {FRAMES:,} frames each, same run, median of "
        f"{REPEATS} interleaved runs:\n"
    )
    print("| command | frames/s, wall-clock incl. start-up | frames/s, training loop (perf/fps) |\n|---|---|---|")
    kernel = os.environ.get("KERNEL") == "1"
    # one process each (--no-overlap), as the earlier committed tables; OVERLAP=1 adds the default
    # (overlapped rollouts: a second process, the second core)
    runs = [
        ("--engine reference", ["--engine", "reference", "--no-overlap"], None, None),
        ("--engine batched", ["--engine", "batched", "--no-overlap"], None, None),
    ]
    if kernel:
        runs.append(
            (
                "--engine batched, ASK4HELP_GRU_KERNEL=python",
                ["--engine", "batched", "--no-overlap"],
                None,
                {"ASK4HELP_GRU_KERNEL": "python"},
            )
        )
    if os.environ.get("NOCACHE") == "1":
        runs.append(
            (
                "--engine batched --no-feature-cache",
                ["--engine", "batched", "--no-feature-cache", "--no-overlap"],
                None,
                None,
            )
        )
    if os.environ.get("ENVS"):
        extra = (["--seq-len", str(SEQ_LEN)] if SEQ_LEN else []) + ["--no-overlap"]
        runs.append(
            (
                " ".join(["--engine batched --envs", os.environ["ENVS"], *extra]),
                ["--engine", "batched", "--envs", os.environ["ENVS"], *extra],
                None,
                None,
            )
        )
        if kernel:
            runs.append(
                (
                    " ".join(["--engine batched --envs", os.environ["ENVS"], *extra, ", ASK4HELP_GRU_KERNEL=python"]),
                    ["--engine", "batched", "--envs", os.environ["ENVS"], *extra],
                    None,
                    {"ASK4HELP_GRU_KERNEL": "python"},
                )
            )
    if os.environ.get("OVERLAP") == "1":  # the rollout in a second process (both cores; rl/overlap.py)
        runs.append(("--engine batched --overlap (the default)", ["--engine", "batched", "--overlap"], None, None))
        if os.environ.get("ENVS"):
            runs.append(
                (
                    f"--engine batched --envs {os.environ['ENVS']} --overlap",
                    ["--engine", "batched", "--envs", os.environ["ENVS"], "--overlap"],
                    None,
                    None,
                )
            )
    if os.environ.get("BEFORE"):
        runs.insert(
            0, (f"before this branch ({os.environ['BEFORE']})", [], str(Path(os.environ["BEFORE"]) / "src"), None)
        )
    samples: dict[str, list] = {name: [] for name, _, _, _ in runs}
    for _ in range(REPEATS):
        for name, flags, src, extra_env in runs:
            samples[name].append(end_to_end(flags, FRAMES, src, extra_env))
    rows = {name: tuple(float(np.median([x[i] for x in v])) for i in (0, 1)) for name, v in samples.items()}
    for name in rows:
        print(f"| {name} | {rows[name][0]:,.0f} | {rows[name][1]:,.0f} |", flush=True)
    ref = rows["--engine reference"]
    for name in rows:
        if name != "--engine reference":
            print(
                f"| ratio {name} / --engine reference | {rows[name][0] / ref[0]:.2f}x "
                f"| {rows[name][1] / ref[1]:.2f}x |"
            )
    if os.environ.get("SB3") == "1":
        sb3 = float(np.median([sb3_help(FRAMES) for _ in range(REPEATS)]))
        print(
            f"| stable-baselines3 PPO (MLP, no recurrence), 16 DummyVecEnv one-env help loops, rollout 64, batch "
            f"256, 4 epochs | {sb3:,.0f} | - |"
        )
        for name in rows:
            print(f"| ratio {name} / stable-baselines3 | {rows[name][0] / sb3:.2f}x | - |")
    if os.environ.get("BREAKDOWN", "1") == "0":
        return
    envs = int(os.environ.get("ENVS", 64))
    print(
        f"\nWhere the time goes (ms per 1,000 frames, default settings at 16 and {envs} envs, 8 updates after a "
        f"warm-up; the median of {REPEATS} runs; share: of that column's total):\n"
    )
    cols = [(e, n, "auto") for n in (16, envs) for e in ("reference", "batched")]
    if kernel:  # the batched columns again with the pure-torch GRU
        cols = [c for n in (16, envs) for c in (("batched", n, "python"), ("batched", n, "auto"))]
    if SEQ_LEN:
        print(f"(batched columns: --seq-len {SEQ_LEN})\n")
    tries: dict = {c: [] for c in cols}
    for _ in range(REPEATS):
        for c in cols:
            tries[c].append(breakdown(c[0], c[1], seq_len=SEQ_LEN if c[0] == "batched" else None, gru=c[2]))
    parts = {c: sorted(v, key=lambda p: p["total"])[len(v) // 2] for c, v in tries.items()}  # the median run
    label = {"auto": "", "python": ", pure-torch GRU"}
    print(
        "| part | " + " | ".join(f"{e} x{n}{label[g]} (share)" for e, n, g in cols) + " |\n|---|" + "---|" * len(cols)
    )
    for name in parts[cols[0]]:
        cells = [f"{1000 * parts[c][name]:,.1f} ({100 * parts[c][name] / parts[c]['total']:.0f}%)" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
