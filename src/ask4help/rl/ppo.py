"""Recurrent PPO (CleanRL style), written once and used for embodied agents and Ask4Help policies.

One update (``PPOTrainer.train`` loops over these until ``cfg.total_steps``):

1. ``collect_rollout``: ``num_steps`` batched env steps, each ONE policy forward over all envs
   (T=1, no grad). :class:`~ask4help.rl.autoreset.AutoresetAdapter` gives both gymnasium
   autoreset modes one step shape: a NEXT_STEP reset-only step is stored with ``valid=0`` (out of
   the loss); termination bootstraps from 0, truncation from V(final observation).
2. GAE over the rollout (:meth:`RolloutBuffer.compute_gae`).
3. ``update_epochs`` epochs of clipped PPO over minibatches that split the ENVS, so each minibatch
   holds whole length-``num_steps`` sequences replayed from the recurrent state at the rollout
   start (``episode_start`` resets the state inside a sequence exactly as during the rollout).
   With ``cfg.seq_len`` the sequences are the rollout's chunks of ``seq_len`` steps instead, each
   replayed from the state the policy had there in the rollout (:meth:`RolloutBuffer.chunked`).

With ``cfg.overlap`` step 1 of update k + 1 runs in a forked process during steps 2-3 of update k
(:mod:`ask4help.rl.overlap`: one update of policy lag; drained before checkpoints).

What changes while training (the weights and the optimizer aside) is one value, ``trainer.state``
(:class:`~ask4help.rl.state.TrainerState`: the rollout state, the update counter, ...), which
:mod:`ask4help.rl.trainer_state` saves and resumes and :mod:`ask4help.rl.overlap` ships. The side
concerns (TensorBoard and the progress bar, the run directory's checkpoints and model) are
callbacks (:mod:`ask4help.rl.callbacks`, Stable-Baselines3's ``BaseCallback`` shape).
The other ranks of a DD-PPO run are reached only through the injected collective
(:mod:`ask4help.rl.collective`: gradients, advantage statistics, KL, logged metrics).

Seeding: the trainer seeds torch, numpy and ``random`` with ``cfg.seed + rank``, samples actions
and minibatch orders from its own ``torch.Generator`` (so two trainers in one process do not
disturb each other) and resets its envs with ``cfg.seed + rank * num_envs``. Call
:func:`~ask4help.rl.torch_helpers.seed_everything` yourself BEFORE building the policy so its
initial weights are reproducible too. The loss math is :mod:`ask4help.rl.ppo_loss`'s.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from ask4help.checkpoint import atomic_write_bytes, observation_spec, save_checkpoint
from ask4help.config import PPOConfig
from ask4help.errors import Ask4HelpError
from ask4help.rl import gru_kernel, overlap, trainer_state
from ask4help.rl.autoreset import AutoresetAdapter
from ask4help.rl.buffer import RolloutBuffer, group_normalized
from ask4help.rl.callbacks import CallbackList, CheckpointCallback, LogCallback, TrainerCallback
from ask4help.rl.collective import Local
from ask4help.rl.logging import EpisodeMetricsHook, EpisodeWindow, default_episode_metrics
from ask4help.rl.ppo_loss import chunk_states, explained_variance, minibatch_loss
from ask4help.rl.run_dir import CONFIG_FILE
from ask4help.rl.state import ResumeWarning, RolloutState, TrainerState
from ask4help.rl.torch_helpers import default_obs_to_tensor, make_adam, seed_everything
from ask4help.threads import limit_torch_threads


class RecurrentActorCritic(nn.Module):
    """What the trainer needs from a policy (subclass it, or duck-type the two methods).

    - ``initial_state(batch_size)`` -> zeros ``(num_layers, B, H)``.
    - ``forward(obs, state, episode_start)``: ``obs`` values are ``(T, B, ...)``, ``episode_start``
      is ``(T, B)`` (1 where the step is the first of an episode; the state is zeroed there BEFORE
      that step). Returns ``logits (T, B, A)``, ``values (T, B)``, ``new_state (L, B, H)``.
      :func:`ask4help.rl.recurrent.masked_gru` does the masking for an ``nn.GRU``.
    """

    def initial_state(self, batch_size: int) -> torch.Tensor:
        raise NotImplementedError

    def forward(
        self, obs: dict[str, torch.Tensor], state: torch.Tensor, episode_start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raise NotImplementedError


@dataclass(frozen=True)
class EnvHooks:
    """How a :class:`PPOTrainer` reads its envs' output (None: the default)."""

    # (numpy obs batch, device) -> dict[str, Tensor (B, ...)]; default: default_obs_to_tensor
    obs_to_tensor: Callable[[Any, Any], dict[str, torch.Tensor]] | None = None
    # infos -> {env_index: {name: value}} (rl/logging.py); default: default_episode_metrics
    episode_metrics: EpisodeMetricsHook | None = None


@dataclass(frozen=True)
class Placement:
    """Where a :class:`PPOTrainer` runs: its torch device, and the collective that reaches the other
    ranks (None: :class:`~ask4help.rl.collective.Local`, one process; or ``TorchDistributed``)."""

    device: str | torch.device = "cpu"
    collective: Local | None = None


def _t1(obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.unsqueeze(0) for k, v in obs.items()}


class PPOTrainer:
    """Recurrent PPO over a gymnasium vector env with (Dict) observations and Discrete actions.

    Args:
        policy: a :class:`RecurrentActorCritic`.
        make_envs: ``make_envs(seed) -> gymnasium.vector.VectorEnv`` with ``cfg.num_envs`` envs.
        cfg: :class:`PPOConfig`.
        out_dir: where ``config.json``, ``tb/`` and ``checkpoints/`` go (None: write nothing).
        run_metadata: stored in every model checkpoint: ``kind`` (default ``"agent"``), ``task``,
            ``observation_spec`` (default: from the env), ``model_config``, ``command``, ``extra``.
        params: the parameters to optimise (default: the policy's with ``requires_grad``); a frozen
            sub-model is never updated. The trainer never calls ``policy.train()/eval()``.
        hooks: :class:`EnvHooks`: the observation batch as tensors, the finished episodes' metrics.
        placement: :class:`Placement`: the device, and the collective (only its rank 0 writes files).
    """

    def __init__(
        self,
        policy: nn.Module,
        make_envs: Callable[[int], Any],
        cfg: PPOConfig,
        out_dir: str | os.PathLike | None = None,
        run_metadata: dict | None = None,
        params: Iterable[nn.Parameter] | None = None,
        hooks: EnvHooks = EnvHooks(),
        placement: Placement = Placement(),
    ):
        cfg.validate()
        self.cfg, self.collective = cfg, placement.collective or Local()
        self.device = torch.device(placement.device)
        if cfg.overlap:
            overlap.check_supported(self.device)
        out = self.collective.broadcast_object(str(out_dir) if out_dir is not None else None)
        self.out_dir = Path(out) if out is not None else None  # rank 0's: the others add their state files
        self.run_metadata = {"kind": "agent", **(run_metadata or {})}
        self._obs_to_tensor_fn = hooks.obs_to_tensor or default_obs_to_tensor
        self.episode_metrics = hooks.episode_metrics or default_episode_metrics

        limit_torch_threads(cfg.torch_threads)  # 0: leave it as the process set it
        seed_everything(cfg.seed + self.rank)
        generator = torch.Generator(device=self.device)  # actions (and, without overlap, minibatches)
        generator.manual_seed(cfg.seed + self.rank)
        update_generator = generator
        if cfg.overlap:  # the rollout runs in another process: the update draws from its own stream
            update_generator = torch.Generator(device=self.device)
            update_generator.manual_seed(overlap.update_generator_seed(cfg.seed, self.rank))
        self.policy = policy.to(self.device)
        self.params = (
            [p for p in self.policy.parameters() if p.requires_grad] if params is None else list(dict.fromkeys(params))
        )  # dedupe, keep order
        if not self.params:
            raise Ask4HelpError("PPOTrainer got no parameters to optimise")
        unique = {id(t): t for t in [*self.policy.parameters(), *self.policy.buffers(), *self.params]}
        self.collective.broadcast_tensors([t.data for t in unique.values()])  # every rank starts identical
        self.optimizer = make_adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)

        self.env_seed = cfg.seed + self.rank * cfg.num_envs
        self.envs = make_envs(self.env_seed)
        if self.envs.num_envs != cfg.num_envs:
            raise Ask4HelpError(f"make_envs built {self.envs.num_envs} envs, cfg.num_envs is {cfg.num_envs}")
        adapter = AutoresetAdapter(self.envs)
        self.run_metadata.setdefault("observation_spec", observation_spec(self.envs.single_observation_space))
        self._rollout_process: overlap.RolloutProcess | None = None  # kept across train() calls
        self.logger = None  # the RunLogger of the train() call in progress (LogCallback's; rank 0 writes)
        self.state = TrainerState(
            RolloutState(adapter, generator, self.device), update_generator, EpisodeWindow(cfg.episode_window)
        )
        self.reset_envs(seed=self.env_seed)

    rank = property(lambda self: self.collective.rank)
    world_size = property(lambda self: self.collective.world_size)
    is_main = property(lambda self: self.collective.is_main)
    adapter = property(lambda self: self.state.rollout.adapter)
    autoreset_mode = property(lambda self: self.state.rollout.adapter.mode)
    global_step = property(lambda self: self.state.rollout.global_step, doc="Env frames so far (all ranks).")
    update = property(lambda self: self.state.update, doc="PPO updates so far.")

    def reset_envs(self, seed: int | None) -> None:
        self._stop_rollout_process()  # its copy of the envs is no longer this trainer's
        obs = self.adapter.reset(seed=seed)
        with torch.no_grad():
            self.state.rollout.new_episodes(obs, self.policy.initial_state(self.cfg.num_envs))

    def obs_to_tensor(self, obs: Any) -> dict[str, torch.Tensor]:
        return self._obs_to_tensor_fn(obs, self.device)

    # ----------------------------------------------------------------- rollout
    @torch.no_grad()
    def collect_rollout(self) -> RolloutBuffer:
        """Run ``num_steps`` batched steps and return the buffer with advantages and returns (the
        one-step GRU calls of the policy, and of a frozen agent inside the envs, on the compiled
        kernel: :func:`ask4help.rl.gru_kernel.acting`); the finished episodes go into the window."""
        buf, finished = self.collect_episodes()
        self._record(finished)
        return buf

    @torch.no_grad()
    def collect_episodes(self) -> tuple[RolloutBuffer, list[dict]]:
        """:meth:`collect_rollout` without the window: ``(buffer, the finished episodes' metrics)``
        (what the overlapped rollout process runs)."""
        with gru_kernel.acting():
            return self._collect_rollout()

    def _record(self, finished: list[dict]) -> None:
        for metrics in finished:
            self.state.window.add(metrics)

    def _collect_rollout(self) -> tuple[RolloutBuffer, list[dict]]:
        cfg, dev, ro, finished = self.cfg, self.device, self.state.rollout, []
        obs_t = self.obs_to_tensor(ro.next_obs)
        buf = RolloutBuffer.empty(
            cfg.num_steps, cfg.num_envs, obs_t, ro.rnn, dev, store_states=cfg.seq_len is not None
        )
        explicit_final = torch.zeros_like(buf.truncated)
        for t in range(cfg.num_steps):
            start = torch.as_tensor(ro.adapter.episode_start, device=dev)
            for k, v in obs_t.items():
                buf.obs[k][t] = v
            buf.episode_start[t] = start
            buf.valid[t] = torch.as_tensor(ro.adapter.valid, device=dev)
            if buf.states is not None:
                buf.states[t] = ro.rnn
            logits, value, ro.rnn = self.policy(_t1(obs_t), ro.rnn, start.unsqueeze(0))
            dist = Categorical(logits=logits[0], validate_args=False)  # our own logits: no argument checks
            action = torch.multinomial(dist.probs, 1, generator=ro.generator).squeeze(-1)
            buf.actions[t], buf.logprobs[t], buf.values[t] = action, dist.log_prob(action), value[0]

            step = ro.adapter.step(action.cpu().numpy())
            ro.global_step += cfg.num_envs * self.world_size
            buf.rewards[t] = torch.as_tensor(step.reward * cfg.reward_scale, dtype=torch.float32, device=dev)
            buf.terminated[t] = torch.as_tensor(step.terminated, device=dev)
            buf.truncated[t] = torch.as_tensor(step.truncated, device=dev)
            if len(step.final_idx):  # the final obs is not the next one: bootstrap from V(final obs)
                idx = torch.as_tensor(step.final_idx, device=dev)
                no_start = torch.zeros((1, len(idx)), dtype=torch.bool, device=dev)
                _, fv, _ = self.policy(_t1(self.obs_to_tensor(step.final_obs)), ro.rnn[:, idx], no_start)
                buf.final_values[t, idx], explicit_final[t, idx] = fv[0], True
            finished += self._track_episodes(step.reward, step.valid, step.done, step.infos)
            ro.next_obs = step.obs
            obs_t = self.obs_to_tensor(step.obs)

        start = torch.as_tensor(ro.adapter.episode_start, device=dev)
        last_value = self.policy(_t1(obs_t), ro.rnn, start.unsqueeze(0))[1][0]
        # otherwise the final obs is the next stored one (NEXT_STEP): its value is the bootstrap
        next_values = torch.cat([buf.values[1:], last_value.unsqueeze(0)])
        buf.final_values = torch.where(buf.truncated & ~explicit_final, next_values, buf.final_values)
        buf.compute_gae(last_value, cfg.gamma, cfg.gae_lambda)
        return buf, finished

    def _track_episodes(self, reward: np.ndarray, valid: np.ndarray, done: np.ndarray, infos: dict) -> list[dict]:
        """Add a step to the running episode counters; the metrics of the episodes it finished."""
        ro, finished = self.state.rollout, []
        ro.ep_return += np.where(valid, reward, 0.0)
        ro.ep_length += valid.astype(np.int64)
        if not done.any():
            return finished
        reported = self.episode_metrics(infos)
        for i in np.flatnonzero(done):
            metrics = dict(reported.get(int(i), {}))
            metrics.setdefault("return", float(ro.ep_return[i]))
            metrics.setdefault("length", float(ro.ep_length[i]))
            finished.append(metrics)
            ro.ep_return[i], ro.ep_length[i] = 0.0, 0
        return finished

    # ----------------------------------------------------------------- update
    def _apply_gradients(self, loss: torch.Tensor) -> float:
        """backward -> mean over ranks -> clip -> Adam step. Returns the grad norm."""
        self.policy.zero_grad(set_to_none=True)
        for p in self.params:
            p.grad = None
        loss.backward()
        self.collective.reduce_gradients(self.params)
        grad_norm = float("nan")
        if self.cfg.max_grad_norm and self.cfg.max_grad_norm > 0:
            grad_norm = float(nn.utils.clip_grad_norm_(self.params, self.cfg.max_grad_norm))
        self.optimizer.step()
        return grad_norm

    def ppo_update(self, buf: RolloutBuffer) -> dict[str, float]:
        """``update_epochs`` epochs of clipped PPO over minibatches of whole sequences (the envs'
        rollouts, or their ``seq_len`` chunks)."""
        cfg, coll = self.cfg, self.collective
        if cfg.norm_adv and cfg.adv_norm_key is not None:
            if cfg.adv_norm_key not in buf.obs:
                raise Ask4HelpError(
                    f"adv_norm_key {cfg.adv_norm_key!r} is not an observation key; expected one of {sorted(buf.obs)}"
                )
            groups = buf.obs[cfg.adv_norm_key]
            n_groups = int(coll.all_max(groups.max().long().reshape(1))) + 1
            buf.normalized_advantages = group_normalized(
                buf.advantages, groups, buf.valid, cfg.adv_norm_min_group, all_sum=coll.all_sum, num_groups=n_groups
            )
        stats_buf = buf
        chunked = cfg.seq_len is not None and cfg.seq_len < buf.num_steps
        if chunked:
            buf = buf.chunked(cfg.seq_len)
        B = buf.valid.shape[1]  # sequences
        per_mb = B // cfg.num_minibatches
        sums: dict[str, float] = {}
        count = 0
        for epoch in range(cfg.update_epochs):
            if chunked and cfg.refresh_chunk_states and epoch > 0:
                buf.initial_state = chunk_states(self.policy, stats_buf, cfg.seq_len)
            perm = torch.randperm(B, device=self.device, generator=self.state.update_generator)
            epoch_kl = []
            for s in range(0, B, per_mb):
                loss, info = minibatch_loss(self.policy, buf, perm[s : s + per_mb], cfg, coll.all_sum)
                info["grad_norm"] = self._apply_gradients(loss)
                epoch_kl.append(info["approx_kl"])
                for k, v in info.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
            if cfg.target_kl is not None and coll.mean(float(np.mean(epoch_kl))) > cfg.target_kl:
                break  # on every rank at once: the KL is the ranks' mean
        stats = {f"train/{k}": v / count for k, v in sums.items()}
        stats["train/explained_variance"] = explained_variance(stats_buf)
        stats["train/lr"] = self.optimizer.param_groups[0]["lr"]
        return stats

    def _update_stats(self, train_stats: dict[str, float]) -> dict[str, float]:
        """``train/*`` averaged over ranks plus ``episode/*`` over the union of the ranks' windows."""
        window = self.state.window
        local = {
            "train": train_stats,
            "episodes": window.episodes,
            "window": {k: (float(np.sum(v)), len(v)) for k, v in window.values.items()},
        }
        gathered = self.collective.gather(local)
        stats: dict[str, float] = {}
        for k in train_stats:
            vals = [g["train"][k] for g in gathered if np.isfinite(g["train"].get(k, np.nan))]
            stats[k] = float(np.mean(vals)) if vals else float("nan")
        sums: dict[str, list] = {}
        for g in gathered:
            for k, (s, n) in g["window"].items():
                acc = sums.setdefault(k, [0.0, 0])
                acc[0], acc[1] = acc[0] + s, acc[1] + n
        stats.update({f"episode/{k}": s / n for k, (s, n) in sums.items() if n})
        stats["episode/count"] = sum(g["episodes"] for g in gathered)
        return stats

    # ----------------------------------------------------------------- main loop
    def train(
        self, progress: bool = True, until_update: int | None = None, callbacks: Iterable[TrainerCallback] = ()
    ) -> dict[str, float]:
        """Train until ``cfg.total_steps`` (or until ``self.update == until_update``, to time-slice a
        job or simulate a kill), or until a callback stops the run (:meth:`stop`). Returns the last
        stats (losses, ``episode/*``, ``global_step``, ``update``). ``callbacks`` run after the
        trainer's own (:mod:`ask4help.rl.callbacks`)."""
        cfg, st = self.cfg, self.state
        num_updates = cfg.num_updates(self.world_size)
        stop = num_updates if until_update is None else min(num_updates, until_update)
        # the rollout process is forked before any callback starts a thread (TensorBoard's writer)
        running = st.update < stop and st.stop_reason is None
        actor = self._rollout_actor() if cfg.overlap and running else None
        files = [CheckpointCallback()] if self.out_dir is not None else []
        cbs, stats = CallbackList([LogCallback(progress), *files, *callbacks]), dict(st.last_stats)
        try:
            cbs.init_callback(self)
            cbs.on_training_start(num_updates)
            while st.update < stop and st.stop_reason is None:
                if cfg.anneal_lr:
                    self._set_lr((1.0 - st.update / num_updates) * cfg.lr)
                buf = self.collect_rollout() if actor is None else self._receive(actor, stop, cbs)
                stats = self.ppo_update(buf)
                st.update += 1
                stats = self._update_stats(stats)
                cbs.on_metrics(stats)
                stats["global_step"], stats["update"] = self.global_step, st.update
                st.last_stats = stats
                cbs.on_update_end()
            if actor is not None and not actor.in_flight and not actor.synced:
                actor.sync_into(st.rollout)  # the trainer holds the rollout state again
            cbs.on_training_end()
        except BaseException:
            self._stop_rollout_process()  # a rollout may be in flight: the process is not reusable
            raise
        finally:
            cbs.close()
        return stats

    def stop(self, reason: str) -> None:
        """End the run after this update (a callback calls it from ``on_metrics``): this update is
        its last, checkpointed with the model like the run's last, and a resumed run stays stopped
        (``state.stop_reason``). Under overlap the callback must have asked for the state of this
        update (:meth:`TrainerCallback.wants_state`), so that no next rollout is in flight."""
        self.state.stop_reason = reason

    def _set_lr(self, lr: float) -> None:
        for g in self.optimizer.param_groups:
            g["lr"] = lr

    def _rollout_actor(self) -> overlap.RolloutProcess:
        """The overlapped rollout process, forked now unless one from an earlier ``train`` lives."""
        if self._rollout_process is None or not self._rollout_process.alive:
            self._stop_rollout_process()
            self._rollout_process = overlap.RolloutProcess(
                self.policy,
                self.collect_episodes,
                self.state.rollout,
                self.cfg.torch_threads or 1,
                name=f"ask4help-rollout-{self.rank}",
            )
        return self._rollout_process

    def _receive(self, actor: overlap.RolloutProcess, stop: int, callbacks: TrainerCallback) -> RolloutBuffer:
        """This update's rollout from the rollout process, then (unless a callback needs the state
        after this update, or this ``train`` call ends with it: the pipeline drains) the next one's."""
        if not actor.in_flight:
            actor.request(self.policy)
        buf, finished, self.state.rollout.global_step = actor.receive()
        self._record(finished)
        if not (self.state.update + 1 >= stop or callbacks.wants_state()):
            actor.request(self.policy)  # acts with the weights before this update
        return buf

    def sync_rollout(self) -> None:
        """Make the trainer's rollout state current: under overlap, copy the rollout process's state
        back (nothing may be in flight: ask for it with :meth:`TrainerCallback.wants_state`)."""
        if self._rollout_process is not None:
            self._rollout_process.sync_into(self.state.rollout)

    def _stop_rollout_process(self) -> None:
        if getattr(self, "_rollout_process", None) is not None:
            self._rollout_process.close()
            self._rollout_process = None

    def close(self) -> None:
        self._stop_rollout_process()
        self.adapter.close()

    # ----------------------------------------------------------------- files
    def write_config(self) -> None:
        """``out_dir/config.json``: PPO config, run metadata, autoreset mode, world size."""
        if self.is_main and self.out_dir is not None:
            blob = {
                "ppo": dataclasses.asdict(self.cfg),
                "run": self.run_metadata,
                "autoreset_mode": self.autoreset_mode,
                "world_size": self.world_size,
            }
            atomic_write_bytes(
                self.out_dir / CONFIG_FILE, (json.dumps(blob, indent=2, sort_keys=True, default=str) + "\n").encode()
            )

    def save_model(self, path: str | os.PathLike) -> None:
        """The policy weights alone, as a model checkpoint (kind from ``run_metadata``)."""
        meta = {**self.run_metadata, "steps": self.global_step}
        meta["extra"] = {
            **(meta.get("extra") or {}),
            "update": self.update,
            "ppo_config": dataclasses.asdict(self.cfg),
        }
        save_checkpoint(path, self.policy.state_dict(), meta)

    def save_checkpoint(self, path: str | os.PathLike) -> Path:
        """A resumable checkpoint directory (collective: every rank calls it at a rollout boundary)."""
        return trainer_state.save(self, Path(path))

    def resume(self, path: str | os.PathLike | None = None) -> Path:
        """Continue from a checkpoint directory, or the newest readable one under a run directory
        (default ``out_dir``): ``trainer.resume(); trainer.train()``. Returns the directory used."""
        self._stop_rollout_process()  # the next train() forks from the loaded state
        return trainer_state.resume(self, Path(path) if path is not None else self.out_dir)


__all__ = [
    "EnvHooks",
    "PPOConfig",
    "PPOTrainer",
    "Placement",
    "RecurrentActorCritic",
    "ResumeWarning",
    "TrainerCallback",
]
