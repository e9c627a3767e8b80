"""Train a task's built-in agent by imitating the task's expert with DAgger (``train-agent --algo dagger``).

The original RoomR baselines (``allenai/ai2thor-rearrangement``) train their agents by imitation of
the greedy expert with DAgger-style teacher forcing; this is that route, for any task that has a
built-in agent and an expert. Online DAgger, as AllenAct runs it:

* ``num_envs`` envs of the ``train-agent`` split step side by side for ``num_steps`` steps per
  rollout. At every step the expert labels the state (``expert.act(env)``: it answers from any
  state), and the action executed is the expert's with probability ``beta`` (teacher forcing),
  else one sampled from the agent's distribution; ``beta`` falls linearly from 1 to ``final_beta``
  (default 0) over the first ``teacher_forcing_steps`` env steps, so the agent learns from the
  states its own mistakes lead to.
* After each rollout, ``epochs`` passes of cross-entropy between the agent's logits and the expert's
  labels over the rollout, through the GRU (truncated back-propagation over the rollout, from
  the recurrent state it started with); each pass is one step on the whole rollout, or with
  ``num_minibatches`` > 1 one step per minibatch of whole env sequences (envs shuffled per pass).
  With ``replay_rollouts`` K > 1 each update trains on the newest rollout and the K - 1 before
  it (DAgger's data aggregation, over a window: Ross et al. train on every state visited so far),
  as K times the envs, each old sequence from the recurrent state it started with when it was
  collected; a pass then makes K times the minibatches.
  With ``shift_pixels`` P > 0 every image frame of a minibatch is moved by its own random offset
  of up to P pixels (DrQ's random shift; the labels are unchanged), against fitting the training
  houses' exact pixels.
  The critic head is not trained (a frozen agent is read through its logits and beliefs only).
* The teacher (``DAggerConfig.teacher``) is the task's expert, or one of the task's own
  ``AgentSpec.teachers`` (objectnav3d's ``search``: it looks for the target before it walks to it, so a
  camera-only student can imitate it). The help loop's expert is never changed by this.
* Defaults: ``config.DAggerConfig``, or the task's own (``AgentSpec.dagger``, e.g. objectnav3d's).
* Every ``checkpoint_every`` env steps the weights are written as
  ``checkpoints/step_N/model.safetensors`` (the same kind of agent checkpoint as PPO's, loadable with
  ``--agent``), and at the end ``model.safetensors``. A DAgger run is not resumable.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from ask4help.agents.registry import AGENT_KIND
from ask4help.checkpoint import atomic_write_bytes, observation_spec, save_checkpoint
from ask4help.config import DAggerConfig, to_dict
from ask4help.envs.hooks import all_envs
from ask4help.errors import Ask4HelpError
from ask4help.rl import gru_kernel
from ask4help.rl.torch_helpers import default_obs_to_tensor, make_adam, seed_everything
from ask4help.shipped import record_path
from ask4help.threads import limit_torch_threads

TRAIN_SPLIT = "train-agent"


def beta_at(cfg: DAggerConfig, step: int) -> float:
    """Probability that the expert's action is the one executed, at env step ``step``: 1 falling
    linearly to ``final_beta`` over ``teacher_forcing_steps``, then ``final_beta``."""
    if cfg.teacher_forcing_steps <= 0:
        return float(cfg.final_beta)
    return float(max(cfg.final_beta, 1.0 - (1.0 - cfg.final_beta) * step / cfg.teacher_forcing_steps))


def random_shift(frames: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Each frame of ``frames`` (..., H, W, C), any dtype, moved by its own random offset of up to
    ``pad`` pixels along each axis, the border repeated (DrQ's random shift: pad by replication,
    crop back to H x W at a random corner). One gather for the whole batch."""
    *lead, h, w, c = frames.shape
    flat = frames.reshape(-1, h, w, c)
    n = flat.shape[0]
    dy = torch.randint(-pad, pad + 1, (n, 1), generator=generator)
    dx = torch.randint(-pad, pad + 1, (n, 1), generator=generator)
    rows = (torch.arange(h)[None] + dy).clamp(0, h - 1)  # (n, H): the source row of each output row
    cols = (torch.arange(w)[None] + dx).clamp(0, w - 1)
    out = flat[torch.arange(n)[:, None, None], rows[:, :, None], cols[:, None, :]]
    return out.reshape(*lead, h, w, c)


def _augment(obs: dict, cfg: DAggerConfig, generator: torch.Generator) -> dict:
    """The minibatch's image observations (uint8 arrays of rank 5: T, B, H, W, C) randomly shifted
    by up to ``cfg.shift_pixels`` (0: unchanged); other keys as they are."""
    if cfg.shift_pixels <= 0:
        return obs
    return {
        k: random_shift(v, cfg.shift_pixels, generator) if v.dtype == torch.uint8 and v.dim() == 5 else v
        for k, v in obs.items()
    }


def _stack(obs_list: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}


@dataclasses.dataclass
class _DAggerRun:
    """A DAgger run between two rollouts: the agent, its teacher and optimizer, the envs where
    they stand, and the rollouts the next update trains on."""

    cfg: DAggerConfig
    agent: torch.nn.Module
    expert: Any
    envs: list
    to_tensor: Callable
    opt: torch.optim.Optimizer
    rng: np.random.Generator  # teacher forcing and minibatch orders
    meta: dict = dataclasses.field(default_factory=dict)  # every checkpoint's metadata, "steps" aside
    obs: list = dataclasses.field(default_factory=list)  # each env's current observation
    state: torch.Tensor | None = None  # the agent's recurrent state
    starts: np.ndarray | None = None  # each env's next step starts an episode
    step: int = 0  # env steps so far
    window: list[dict] = dataclasses.field(default_factory=list)  # the finished episodes' metrics
    replay: deque = dataclasses.field(default_factory=deque)  # the rollouts each update trains on, newest last
    gradient_steps: int = 0
    shift_gen: torch.Generator | None = None  # the augmentation's own draws (none when off)


def _start(task, cfg: DAggerConfig, agent_cfg: Any, init_from: str | Path | None) -> tuple[_DAggerRun, Any]:
    """The run before its first rollout (its envs built, not reset) and the agent's model config
    (``init_from``'s when given)."""
    task.check_split(TRAIN_SPLIT)
    if cfg.num_envs % cfg.num_minibatches:
        raise Ask4HelpError(
            f"DAgger: num_envs ({cfg.num_envs}) must be a multiple of num_minibatches "
            f"({cfg.num_minibatches}): minibatches split envs"
        )
    if cfg.torch_threads:
        limit_torch_threads(cfg.torch_threads)
    seed_everything(cfg.seed)
    expert = task.make_teacher(cfg.teacher)  # before the envs: an unknown teacher fails fast
    envs = [task.env(TRAIN_SPLIT, cfg.seed + i) for i in range(cfg.num_envs)]
    if init_from is not None:
        from ask4help.agents.registry import load_agent

        agent = load_agent(init_from, task, envs[0]).requires_grad_(True)  # loaded frozen: train it again
        agent_cfg = agent.cfg
    else:
        agent_cfg = task.agent_config_class()() if agent_cfg is None else agent_cfg  # the task's own defaults
        agent = task.new_agent(envs[0], agent_cfg)
    to_tensor = task.obs_to_tensor or default_obs_to_tensor
    opt = make_adam(agent.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
    rng = np.random.default_rng([cfg.seed, 2022])
    return _DAggerRun(cfg, agent, expert, envs, to_tensor, opt, rng), agent_cfg


def _metadata(task, run: _DAggerRun, agent_cfg: Any, command: str | None, init_from, task_ref) -> dict:
    """What every checkpoint of the run records (``steps`` aside)."""
    cfg = run.cfg
    extra = {
        "train_split": TRAIN_SPLIT,
        "task_ref": task_ref or task.name,
        "algo": "dagger",
        "dagger_config": dataclasses.asdict(cfg),
        "expert": getattr(run.expert, "name", type(run.expert).__name__),
        "teacher": cfg.teacher,
        "init_from": record_path(init_from),
    }
    if dataclasses.is_dataclass(task.config):
        extra["task_config"] = dataclasses.asdict(task.config)
    return {
        "kind": AGENT_KIND,
        "task": task.name,
        "observation_spec": observation_spec(run.envs[0].observation_space),
        "model_config": to_dict(agent_cfg),
        "command": command or " ".join(sys.argv),
        "extra": extra,
    }


def _reset(run: _DAggerRun) -> None:
    """Reset every env (seeded) and the agent's state: the first rollout's start."""
    cfg = run.cfg
    run.obs = [env.reset(seed=cfg.seed * 10_000 + i)[0] for i, env in enumerate(run.envs)]
    run.state = run.agent.initial_state(cfg.num_envs)
    run.starts = np.ones(cfg.num_envs, dtype=bool)
    run.replay = deque(maxlen=cfg.replay_rollouts)
    run.shift_gen = torch.Generator().manual_seed(cfg.seed + 7)


def _collect_rollout(run: _DAggerRun, beta: float) -> tuple:
    """``num_steps`` steps of every env, the expert's action executed with probability ``beta``
    (else the agent's sample): ``(obs (T, B, ...), episode starts, the expert's labels, the
    agent's state before the rollout)``."""
    cfg, agent, starts = run.cfg, run.agent, run.starts
    h0 = run.state.detach().clone()
    b_obs, b_starts, b_labels = [], [], []
    agent.eval()
    for _ in range(cfg.num_steps):
        batch = _stack(run.obs)
        b_obs.append(batch)
        b_starts.append(starts.copy())
        with torch.no_grad(), gru_kernel.acting():
            out = agent.step(run.to_tensor(batch, "cpu"), run.state, torch.as_tensor(starts))
            run.state = out.state
            sampled = torch.distributions.Categorical(logits=out.logits).sample().numpy()
        labels = np.array([run.expert.act(env) for env in run.envs], dtype=np.int64)
        b_labels.append(labels)
        forced = run.rng.random(cfg.num_envs) < beta
        actions = np.where(forced, labels, sampled)
        for i, env in enumerate(run.envs):
            o, _, term, trunc, info = env.step(int(actions[i]))
            starts[i] = term or trunc
            if starts[i]:
                run.window.append(dict(info.get("episode_metrics") or {}))
                o, _ = env.reset()
            run.obs[i] = o
        run.step += cfg.num_envs
    agent.train()
    return (
        {k: torch.as_tensor(np.stack([b[k] for b in b_obs])) for k in b_obs[0]},  # (T, B, ...)
        torch.as_tensor(np.stack(b_starts)),
        torch.as_tensor(np.stack(b_labels)),
        h0,
    )


def _train_on_replay(run: _DAggerRun) -> tuple[torch.Tensor, float]:
    """``epochs`` passes of cross-entropy over the replayed rollouts: ``(the last minibatch's loss,
    the last pass's accuracy)``."""
    cfg, agent, replay = run.cfg, run.agent, run.replay
    if len(replay) == 1:
        seq, seq_starts, labels_tb, h_start = replay[0]
    else:  # the newest rollout and the ones kept before it, side by side as more envs
        seq = {k: torch.cat([r[0][k] for r in replay], dim=1) for k in replay[0][0]}
        seq_starts, labels_tb, h_start = (torch.cat([r[i] for r in replay], dim=1) for i in (1, 2, 3))
    n_seq = seq_starts.shape[1]
    for _ in range(cfg.epochs):
        # minibatches of whole env sequences (num_envs / num_minibatches each); one minibatch is the
        # whole rollout (no RNG drawn)
        n_groups = cfg.num_minibatches * len(replay)
        groups = np.split(run.rng.permutation(n_seq), n_groups) if n_groups > 1 else [slice(None)]
        hits = 0
        for idx in groups:
            idx_t = torch.as_tensor(idx) if not isinstance(idx, slice) else idx
            mb_obs = _augment({k: v[:, idx_t] for k, v in seq.items()}, cfg, run.shift_gen)
            logits, _, _ = agent(mb_obs, h_start[:, idx_t], seq_starts[:, idx_t])
            mb_target = labels_tb[:, idx_t].reshape(-1)
            loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), mb_target)
            run.opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            run.opt.step()
            run.gradient_steps += 1
            with torch.no_grad():
                hits += int((logits.argmax(-1).reshape(-1) == mb_target).sum())
    return loss, hits / labels_tb.numel()  # accuracy: of the last pass, each minibatch before its own step


def _log_update(
    writer, run: _DAggerRun, stats: dict, loss: torch.Tensor, accuracy: float, beta: float, fps: float
) -> dict:
    """Write the update's scalars; the statistics after it (the episode window's means, when it
    has episodes, else ``stats``'s, with this update's loss, accuracy, beta, gradient steps)."""
    step = run.step
    writer.add_scalar("train/loss", loss.item(), step)
    writer.add_scalar("train/accuracy", accuracy, step)
    writer.add_scalar("train/beta", beta, step)
    writer.add_scalar("perf/fps", fps, step)
    run.window = window = run.window[-200:]
    if window:
        keys = [
            k
            for k in ("success", "fixed_strict", "misplaced", "energy", "episode_length")
            if any(k in w for w in window)
        ]  # the task's own metrics only
        stats = {k: float(np.nanmean([w.get(k, np.nan) for w in window])) for k in keys}
        for k, v in stats.items():
            writer.add_scalar(f"episode/{k}", v, step)
    writer.add_scalar("train/gradient_steps", run.gradient_steps, step)
    stats.update(
        steps=step,
        loss=round(loss.item(), 4),
        accuracy=round(accuracy, 4),
        beta=round(beta, 4),
        gradient_steps=run.gradient_steps,
    )
    return stats


def _save(run: _DAggerRun, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, run.agent.state_dict(), {**run.meta, "steps": run.step})


def train_agent_dagger(
    task,
    out_dir: Path,
    cfg: DAggerConfig,
    agent_cfg: Any = None,
    command: str | None = None,
    progress: bool = True,
    init_from: str | Path | None = None,
    task_ref: str | None = None,
) -> dict:
    """Train a fresh built-in agent of the :class:`ask4help.Task` ``task`` by DAgger (or, with
    ``init_from``, continue from the weights of an agent checkpoint of the task, its model config
    included; a new optimizer and beta schedule); returns the last window's statistics. ``task_ref``:
    how the task was named (recorded; default its name)."""
    from torch.utils.tensorboard import SummaryWriter

    run, agent_cfg = _start(task, cfg, agent_cfg, init_from)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run.meta = _metadata(task, run, agent_cfg, command, init_from, task_ref)
    atomic_write_bytes(
        out_dir / "config.json",
        (
            json.dumps({"dagger": dataclasses.asdict(cfg), "run": run.meta}, indent=2, sort_keys=True, default=str)
            + "\n"
        ).encode(),
    )
    writer = SummaryWriter(log_dir=str(out_dir / "tb"))
    with all_envs(run.envs, "lookup_observations"):  # envs that can look them up do (the same values)
        stats = _run(run, cfg, writer, out_dir, progress)
    _save(run, out_dir / "model.safetensors")
    writer.close()
    for env in run.envs:
        env.close()
    return stats


def _run(run: _DAggerRun, cfg: DAggerConfig, writer, out_dir: Path, progress: bool) -> dict:
    """Every rollout and its training, checkpoints on the way; the last update's statistics."""
    _reset(run)
    next_ckpt = cfg.checkpoint_every or None
    stats: dict = {}
    t0 = time.time()
    while run.step < cfg.total_steps:
        beta = beta_at(cfg, run.step)
        run.replay.append(_collect_rollout(run, beta))
        loss, accuracy = _train_on_replay(run)
        fps = run.step / max(time.time() - t0, 1e-9)
        stats = _log_update(writer, run, stats, loss, accuracy, beta, fps)
        if progress:
            print(json.dumps(stats), file=sys.stderr, flush=True)
        if next_ckpt is not None and run.step >= next_ckpt:
            _save(run, out_dir / "checkpoints" / f"step_{run.step:012d}" / "model.safetensors")
            while next_ckpt <= run.step:
                next_ckpt += cfg.checkpoint_every
    return stats


def check_dagger_task(task) -> None:
    if task.agent is None:
        task.new_agent(None)  # the one-line error: no built-in agent
    if task.make_expert is None:
        raise Ask4HelpError(f"task {task.name!r} has no expert to imitate")


__all__ = ["DAggerConfig", "beta_at", "check_dagger_task", "train_agent_dagger"]
