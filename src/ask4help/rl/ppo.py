"""Recurrent PPO (CleanRL style), written once and used for embodied agents and Ask4Help policies.

Overview of one update (``PPOTrainer.train`` loops over these until ``total_steps``):

1. ``collect_rollout``: ``num_steps`` batched env steps; each step is ONE policy forward over all
   envs (T=1, no grad). Gymnasium autoreset is handled explicitly:

   - NEXT_STEP (gymnasium's default): the step after a done only resets the env (the action is
     ignored, reward 0). That transition is stored with ``valid=0`` and excluded from the loss;
     the observation it acted on is the episode's final observation, so V(final obs) is simply
     the next stored value and a truncated episode bootstraps from it.
   - SAME_STEP: the done step already returns the reset observation; the final observation is
     in ``infos["final_obs"]``. For truncated envs one extra forward computes V(final obs).
   - DISABLED is refused (:class:`Ask4HelpError`).

   Termination bootstraps from 0, truncation (time limit) from V(final observation).
2. GAE over the rollout (``RolloutBuffer.compute_gae``).
3. ``update_epochs`` epochs of clipped-PPO over minibatches that split the ENVS, so every
   minibatch holds whole length-``num_steps`` sequences replayed from the recurrent state at the
   rollout start (``episode_start`` flags reset the state inside the sequence exactly as during
   the rollout).

Checkpoints and exact resume
----------------------------
(The files, their schemas and finding the checkpoint to resume from: :mod:`ask4help.rl.trainer_state`.)
Checkpoints are only taken at rollout boundaries, as a directory
``out_dir/checkpoints/step_<global step>/`` with ``model.safetensors`` (the policy weights plus
run metadata; loadable on its own with :func:`ask4help.checkpoint.load_checkpoint`) and
``trainer_state.safetensors`` (optimizer tensors, torch RNG, the current observation batch,
recurrent state, episode-start / pending-autoreset flags, running episode counters; JSON metadata
holds step/update counters, Adam's param groups, numpy and python RNG states, the episode-stat
window and the envs' states). Env internals are captured by an optional ``get_state()`` /
``set_state(state)`` pair of JSON-able dicts on each sub-env (found through gymnasium wrappers;
it must include the env's RNG and everything wrappers would otherwise keep, e.g. a step counter
for a time limit), or on the vector env itself (``get_state() -> list``, ``set_state(list)``).
Without them resume still works but starts fresh episodes (a warning says it is not exact).

Seeding: ``PPOTrainer`` seeds torch, numpy and ``random`` from ``cfg.seed`` (+ rank), samples
actions and minibatch orders from its own ``torch.Generator`` (seeded the same way, so trainers in
one process do not disturb each other) and resets the envs with ``cfg.seed``; call
:func:`seed_everything` yourself BEFORE building the policy so its initial weights are
reproducible too. All of these RNG states are saved in checkpoints.

Distributed (DD-PPO) seams, used by :mod:`ask4help.rl.distributed`: ``rank``/``world_size``
attributes (0/1), only rank 0 writes logs and the checkpoint directory (``save_checkpoint`` is
still called on every rank, so DD-PPO ranks can add their own state file), every gradient step
goes through ``_apply_gradients`` which calls ``_reduce_gradients`` (a no-op here) between
backward and clip+step, and ``_mean_kl`` / ``_update_stats`` / ``_trainer_state`` /
``_load_trainer_state`` are the points a distributed subclass overrides.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from ask4help.checkpoint import (atomic_write_bytes, load_checkpoint, observation_spec,
                                 save_checkpoint)
from ask4help.config import PPOConfig, from_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.rl.buffer import RolloutBuffer, group_normalized, masked_mean, masked_moments
from ask4help.rl.logging import EpisodeMetricsHook, EpisodeWindow, RunLogger, default_episode_metrics
from ask4help.rl.trainer_state import (CONFIG_FILE, MODEL_FILE, TRAINER_STATE_FILE, TRAINER_STATE_KIND,  # noqa: F401
                                       ResumeWarning, RunConfigFile, TrainerStateExtra, _json_rng_numpy,
                                       _json_rng_python, _obs_items, _set_rng_numpy, _set_rng_python,
                                       checkpoint_dirs, first_readable, latest_checkpoint, read_run_config)

# --------------------------------------------------------------------------- config
# --------------------------------------------------------------------------- policy interface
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

    def forward(self, obs: dict[str, torch.Tensor], state: torch.Tensor,
                episode_start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raise NotImplementedError


# --------------------------------------------------------------------------- helpers
def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global RNG and torch."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def default_obs_to_tensor(obs: Any, device: torch.device | str) -> dict[str, torch.Tensor]:
    """numpy batch -> dict of tensors ``(B, ...)``, dtypes kept (the policy casts as it likes)."""
    if not isinstance(obs, Mapping):
        obs = {"obs": obs}
    out = {}
    for k, v in obs.items():
        v = np.asarray(v)
        if v.dtype.kind in "USO":  # a text mission, say: the policy needs its own obs_to_tensor
            raise Ask4HelpError(f"observation {k!r} ({v.dtype}) cannot become a tensor: pass PPOTrainer an "
                                "obs_to_tensor that turns it into numbers (or drop it with a wrapper)")
        out[k] = torch.as_tensor(v, device=device)
    return out


def _autoreset_mode(envs) -> str:
    from gymnasium.vector import AutoresetMode

    mode = envs.metadata.get("autoreset_mode")
    if mode is None:
        raise Ask4HelpError("vector env metadata has no 'autoreset_mode'; build it with gymnasium "
                            ">= 1.0 (SyncVectorEnv/AsyncVectorEnv) or set metadata['autoreset_mode']")
    mode = AutoresetMode(mode)
    if mode == AutoresetMode.DISABLED:
        raise Ask4HelpError("autoreset_mode DISABLED is not supported by PPOTrainer: use "
                            "NEXT_STEP (gymnasium's default) or SAME_STEP")
    return mode.value


def _stack_final_obs(final_obs: np.ndarray, idx: np.ndarray) -> Any:
    """``infos["final_obs"]`` is an object array of per-env observations; stack those in ``idx``."""
    items = [final_obs[i] for i in idx]
    if isinstance(items[0], Mapping):
        return {k: np.stack([np.asarray(o[k]) for o in items]) for k in items[0]}
    return np.stack([np.asarray(o) for o in items])


# --------------------------------------------------------------------------- trainer
class PPOTrainer:
    """Recurrent PPO over a gymnasium vector env with Dict observations and Discrete actions.

    Args:
        policy: a :class:`RecurrentActorCritic`.
        make_envs: ``make_envs(seed) -> gymnasium.vector.VectorEnv`` with ``cfg.num_envs`` envs.
        cfg: :class:`PPOConfig`.
        out_dir: where ``config.json``, ``tb/`` and ``checkpoints/`` go (None: write nothing).
        run_metadata: stored in every model checkpoint: ``kind`` (default ``"agent"``), ``task``,
            ``observation_spec`` (default: from the env), ``model_config``, ``command``, ``extra``.
        obs_to_tensor: ``(numpy obs batch, device) -> dict[str, Tensor (B, ...)]``.
        params: the parameters to optimise (default: the policy's with ``requires_grad``). The
            optimizer only ever sees these, so a frozen sub-model is never updated.
        episode_metrics: hook ``infos -> {env_index: {name: value}}`` (see ``rl/logging.py``).
        rank, world_size: distributed seams (only rank 0 writes).

    The trainer never calls ``policy.train()`` / ``policy.eval()``: a frozen sub-model keeps the
    mode its owner set.
    """

    def __init__(self, policy: nn.Module, make_envs: Callable[[int], Any], cfg: PPOConfig,
                 out_dir: str | os.PathLike | None = None, run_metadata: dict | None = None,
                 obs_to_tensor: Callable[[Any, Any], dict[str, torch.Tensor]] | None = None,
                 device: str | torch.device = "cpu", params: Iterable[nn.Parameter] | None = None,
                 episode_metrics: EpisodeMetricsHook | None = None, rank: int = 0,
                 world_size: int = 1):
        cfg.validate()
        self.cfg = cfg
        self.rank, self.world_size = rank, world_size
        self.device = torch.device(device)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.run_metadata = dict(run_metadata or {})
        self.run_metadata.setdefault("kind", "agent")
        self._obs_to_tensor_fn = obs_to_tensor or default_obs_to_tensor
        self.episode_metrics = episode_metrics or default_episode_metrics

        if cfg.torch_threads > 0:
            torch.set_num_threads(cfg.torch_threads)
        seed_everything(cfg.seed + rank)
        # the trainer's own RNG (action sampling, minibatch order): two trainers in one process
        # do not disturb each other, and it is saved in checkpoints
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed + rank)
        self.policy = policy.to(self.device)
        if params is None:
            self.params = [p for p in self.policy.parameters() if p.requires_grad]
        else:
            self.params = list(dict.fromkeys(params))  # dedupe, keep order
        if not self.params:
            raise Ask4HelpError("PPOTrainer got no parameters to optimise")
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)

        self.env_seed = cfg.seed + rank * cfg.num_envs
        self.envs = make_envs(self.env_seed)
        if self.envs.num_envs != cfg.num_envs:
            raise Ask4HelpError(f"make_envs built {self.envs.num_envs} envs, cfg.num_envs is "
                                f"{cfg.num_envs}")
        self.autoreset_mode = _autoreset_mode(self.envs)
        self.run_metadata.setdefault("observation_spec",
                                     observation_spec(self.envs.single_observation_space))

        self.global_step = 0
        self.update = 0
        self.window = EpisodeWindow(cfg.episode_window)
        self.last_stats: dict[str, float] = {}
        self._reset_envs(seed=self.env_seed)

    # ----------------------------------------------------------------- env / state bookkeeping
    def _reset_envs(self, seed: int | None) -> None:
        obs, _ = self.envs.reset(seed=seed)
        B = self.cfg.num_envs
        self.next_obs = obs
        self.next_episode_start = np.ones(B, dtype=bool)
        self.autoreset = np.zeros(B, dtype=bool)  # NEXT_STEP: the next step only resets the env
        self.ep_return = np.zeros(B, dtype=np.float64)
        self.ep_length = np.zeros(B, dtype=np.int64)
        with torch.no_grad():
            self.state = self.policy.initial_state(B).to(self.device)

    def obs_to_tensor(self, obs: Any) -> dict[str, torch.Tensor]:
        return self._obs_to_tensor_fn(obs, self.device)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # ----------------------------------------------------------------- rollout
    def collect_rollout(self) -> RolloutBuffer:
        """Run ``num_steps`` batched steps and return the buffer with advantages and returns."""
        cfg = self.cfg
        T, B = cfg.num_steps, cfg.num_envs
        same_step = self.autoreset_mode == "SameStep"
        obs_t = self.obs_to_tensor(self.next_obs)
        start = self.next_episode_start.copy()
        buf = RolloutBuffer.empty(T, B, obs_t, self.state, self.device)
        with torch.no_grad():
            for t in range(T):
                start_t = torch.as_tensor(start, device=self.device)
                for k, v in obs_t.items():
                    buf.obs[k][t] = v
                buf.episode_start[t] = start_t
                logits, value, new_state = self.policy(
                    {k: v.unsqueeze(0) for k, v in obs_t.items()}, self.state, start_t.unsqueeze(0))
                dist = Categorical(logits=logits[0])
                action = torch.multinomial(dist.probs, 1, generator=self.generator).squeeze(-1)
                buf.actions[t] = action
                buf.logprobs[t] = dist.log_prob(action)
                buf.values[t] = value[0]
                valid = np.ones(B, dtype=bool) if same_step else ~self.autoreset
                buf.valid[t] = torch.as_tensor(valid, device=self.device)

                obs, reward, term, trunc, infos = self.envs.step(action.cpu().numpy())
                self.state = new_state
                self.global_step += B * self.world_size
                term, trunc = np.asarray(term, dtype=bool), np.asarray(trunc, dtype=bool)
                reward = np.asarray(reward, dtype=np.float64)
                buf.rewards[t] = torch.as_tensor(reward * cfg.reward_scale, dtype=torch.float32, device=self.device)
                buf.terminated[t] = torch.as_tensor(term, device=self.device)
                buf.truncated[t] = torch.as_tensor(trunc & ~term, device=self.device)
                done = term | trunc

                if same_step and (trunc & ~term).any():  # bootstrap from V(final obs)
                    idx = np.flatnonzero(trunc & ~term)
                    final = self.obs_to_tensor(_stack_final_obs(infos["final_obs"], idx))
                    idx_t = torch.as_tensor(idx, device=self.device)
                    _, fv, _ = self.policy({k: v.unsqueeze(0) for k, v in final.items()},
                                           new_state[:, idx_t],
                                           torch.zeros((1, len(idx)), dtype=torch.bool,
                                                       device=self.device))
                    buf.final_values[t, idx_t] = fv[0]

                self._track_episodes(reward, valid, done, infos)
                if same_step:
                    start = done
                else:
                    start = self.autoreset.copy()  # a reset step returns a fresh episode's obs
                    self.autoreset = done
                self.next_obs = obs
                obs_t = self.obs_to_tensor(obs)

            start_t = torch.as_tensor(start, device=self.device)
            _, last_value, _ = self.policy({k: v.unsqueeze(0) for k, v in obs_t.items()},
                                           self.state, start_t.unsqueeze(0))
        self.next_episode_start = start
        last_value = last_value[0]
        if not same_step:  # the final obs is the next stored obs (or next_obs at the end)
            next_values = torch.cat([buf.values[1:], last_value.unsqueeze(0)])
            buf.final_values = torch.where(buf.truncated, next_values, buf.final_values)
        buf.compute_gae(last_value, cfg.gamma, cfg.gae_lambda)
        return buf

    def _track_episodes(self, reward: np.ndarray, valid: np.ndarray, done: np.ndarray,
                        infos: dict) -> None:
        self.ep_return += np.where(valid, reward, 0.0)
        self.ep_length += valid.astype(np.int64)
        if not done.any():
            return
        reported = self.episode_metrics(infos)
        for i in np.flatnonzero(done):
            metrics = dict(reported.get(int(i), {}))
            metrics.setdefault("return", float(self.ep_return[i]))
            metrics.setdefault("length", float(self.ep_length[i]))
            self.window.add(metrics)
            self.ep_return[i] = 0.0
            self.ep_length[i] = 0

    # ----------------------------------------------------------------- update
    def _minibatch_loss(self, buf: RolloutBuffer, mb: torch.Tensor) -> tuple[torch.Tensor, dict]:
        cfg = self.cfg
        logits, values, _ = self.policy({k: v[:, mb] for k, v in buf.obs.items()},
                                        buf.initial_state[:, mb], buf.episode_start[:, mb])
        mask = buf.valid[:, mb]
        dist = Categorical(logits=logits)
        newlogp = dist.log_prob(buf.actions[:, mb])
        logratio = newlogp - buf.logprobs[:, mb]
        ratio = logratio.exp()
        with torch.no_grad():
            approx_kl = masked_mean((ratio - 1) - logratio, mask)
            clipfrac = masked_mean(((ratio - 1).abs() > cfg.clip_coef).float(), mask)

        if buf.normalized_advantages is not None:  # normalised per group over the rollout
            adv = buf.normalized_advantages[:, mb]
        else:
            adv = buf.advantages[:, mb]
            if cfg.norm_adv:
                mean, std = masked_moments(adv, mask)
                adv = (adv - mean) / (std + 1e-8)
        pg_loss = masked_mean(torch.max(-adv * ratio,
                                        -adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)),
                              mask)
        ret, old_v = buf.returns[:, mb], buf.values[:, mb]
        if cfg.clip_vloss:
            v_clipped = old_v + (values - old_v).clamp(-cfg.clip_coef, cfg.clip_coef)
            v_loss = 0.5 * masked_mean(torch.max((values - ret) ** 2, (v_clipped - ret) ** 2), mask)
        else:
            v_loss = 0.5 * masked_mean((values - ret) ** 2, mask)
        entropy = masked_mean(dist.entropy(), mask)
        loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
        return loss, {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(),
                      "entropy": entropy.item(), "approx_kl": approx_kl.item(),
                      "clipfrac": clipfrac.item()}

    def _reduce_gradients(self) -> None:
        """All-reduce gradients across ranks (DD-PPO). A no-op for a single process."""

    def _apply_gradients(self, loss: torch.Tensor) -> float:
        """backward -> ``_reduce_gradients`` -> clip -> optimizer step. Returns the grad norm."""
        self.policy.zero_grad(set_to_none=True)
        for p in self.params:
            p.grad = None
        loss.backward()
        self._reduce_gradients()
        grad_norm = float("nan")
        if self.cfg.max_grad_norm and self.cfg.max_grad_norm > 0:
            grad_norm = float(nn.utils.clip_grad_norm_(self.params, self.cfg.max_grad_norm))
        self.optimizer.step()
        return grad_norm

    def ppo_update(self, buf: RolloutBuffer) -> dict[str, float]:
        """``update_epochs`` epochs of clipped PPO over env-split minibatches."""
        cfg = self.cfg
        B = cfg.num_envs
        per_mb = B // cfg.num_minibatches
        if cfg.norm_adv and cfg.adv_norm_key is not None:
            if cfg.adv_norm_key not in buf.obs:
                raise Ask4HelpError(f"adv_norm_key {cfg.adv_norm_key!r} is not an observation key; "
                                    f"expected one of {sorted(buf.obs)}")
            buf.normalized_advantages = group_normalized(
                buf.advantages, buf.obs[cfg.adv_norm_key], buf.valid, cfg.adv_norm_min_group)
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.update_epochs):
            perm = torch.randperm(B, device=self.device, generator=self.generator)
            epoch_kl = []
            for s in range(0, B, per_mb):
                loss, info = self._minibatch_loss(buf, perm[s:s + per_mb])
                info["grad_norm"] = self._apply_gradients(loss)
                epoch_kl.append(info["approx_kl"])
                for k, v in info.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
            if cfg.target_kl is not None and self._mean_kl(epoch_kl) > cfg.target_kl:
                break
        stats = {f"train/{k}": v / count for k, v in sums.items()}
        m = buf.valid
        y, v = buf.returns[m], buf.values[m]
        var_y = torch.var(y) if y.numel() > 1 else torch.tensor(0.0)
        stats["train/explained_variance"] = (float("nan") if var_y == 0
                                             else float(1 - torch.var(y - v) / var_y))
        stats["train/lr"] = self.optimizer.param_groups[0]["lr"]
        return stats

    def _mean_kl(self, epoch_kl: list[float]) -> float:
        """The epoch's mean approx KL for ``target_kl`` (DD-PPO: averaged over ranks so every
        rank stops at the same epoch)."""
        return float(np.mean(epoch_kl))

    def _update_stats(self, train_stats: dict[str, float]) -> dict[str, float]:
        """One update's logged stats: ``train/*`` plus the episode window (DD-PPO: over ranks)."""
        stats = dict(train_stats)
        stats.update({f"episode/{k}": v for k, v in self.window.means().items()})
        stats["episode/count"] = self.window.episodes
        return stats

    def _set_lr(self) -> None:
        if self.cfg.anneal_lr:
            frac = 1.0 - self.update / self.cfg.num_updates(self.world_size)
            for g in self.optimizer.param_groups:
                g["lr"] = frac * self.cfg.lr

    # ----------------------------------------------------------------- main loop
    def train(self, progress: bool = True, until_update: int | None = None) -> dict[str, float]:
        """Train until ``cfg.total_steps`` (or, to simulate an interruption / time-slice a job,
        until ``self.update == until_update``). Returns the last stats (losses, ``episode/*``
        window means, ``global_step``, ``update``)."""
        cfg = self.cfg
        num_updates = cfg.num_updates(self.world_size)
        self.write_config()
        writes = self.is_main and self.out_dir is not None
        logger = RunLogger(self.out_dir / "tb" if writes else None, total_steps=cfg.total_steps,
                           start_step=self.global_step, progress=progress, enabled=self.is_main)
        stats = dict(self.last_stats)
        wrote_model = False
        try:
            while self.update < num_updates:
                if until_update is not None and self.update >= until_update:
                    break
                self._set_lr()
                prev_step = self.global_step
                buf = self.collect_rollout()
                stats = self.ppo_update(buf)
                self.update += 1
                stats = self._update_stats(stats)
                # a disabled logger (ranks > 0) has no clock: fps is only measured on rank 0
                stats["perf/fps"] = logger.fps(self.global_step) if logger.enabled else float("nan")
                last = self.update == num_updates
                if last or not cfg.log_every or self.global_step // cfg.log_every > prev_step // cfg.log_every:
                    logger.scalars(stats, self.global_step)
                logger.progress(self.global_step, stats)
                stats["global_step"], stats["update"] = self.global_step, self.update
                self.last_stats = stats
                ce = cfg.checkpoint_every
                due = last or (ce and self.global_step // ce > prev_step // ce)
                if self.out_dir is not None and due:
                    # every rank calls it; only rank 0 writes (DD-PPO ranks add their own state)
                    self.save_checkpoint(self.out_dir / "checkpoints" / f"step_{self.global_step:012d}")
                    if last and self.is_main:
                        self.save_model(self.out_dir / MODEL_FILE)
                        wrote_model = True
            # a run killed after its final checkpoint and before its model: resuming that
            # checkpoint runs no update, so the model is written here
            if writes and self.update >= num_updates and not wrote_model and not self._model_is_current():
                self.save_model(self.out_dir / MODEL_FILE)
        finally:
            logger.close()
        return stats

    def _model_is_current(self) -> bool:
        """Whether ``out_dir/model.safetensors`` holds this trainer's current step."""
        from ask4help.checkpoint import read_checkpoint_meta

        try:
            return read_checkpoint_meta(self.out_dir / MODEL_FILE).get("steps") == self.global_step
        except CheckpointError:
            return False

    def close(self) -> None:
        self.envs.close()

    # ----------------------------------------------------------------- files
    def write_config(self) -> None:
        """``out_dir/config.json``: PPO config, run metadata, autoreset mode."""
        if not (self.is_main and self.out_dir is not None):
            return
        blob = {"ppo": dataclasses.asdict(self.cfg), "run": self.run_metadata,
                "autoreset_mode": self.autoreset_mode, "world_size": self.world_size}
        atomic_write_bytes(self.out_dir / CONFIG_FILE,
                           (json.dumps(blob, indent=2, sort_keys=True, default=str) + "\n").encode())

    def _model_meta(self) -> dict:
        meta = dict(self.run_metadata)
        meta["steps"] = self.global_step
        extra = dict(meta.get("extra") or {})
        extra.update({"update": self.update, "ppo_config": dataclasses.asdict(self.cfg)})
        meta["extra"] = extra
        return meta

    def save_model(self, path: str | os.PathLike) -> None:
        """The policy weights alone, as a model checkpoint (kind from ``run_metadata``)."""
        save_checkpoint(path, self.policy.state_dict(), self._model_meta())

    def _env_state_io(self) -> tuple[Callable[[], list] | None, Callable[[list], None] | None]:
        """(get, set) for the envs' internal state, or (None, None) when they do not offer it."""
        for v in (self.envs, self.envs.unwrapped):
            if callable(getattr(v, "get_state", None)) and callable(getattr(v, "set_state", None)):
                if not getattr(v, "can_save_state", True):  # e.g. a help loop over envs without state
                    return None, None
                return (lambda: list(v.get_state())), (lambda s: v.set_state(s))
        subs = getattr(self.envs.unwrapped, "envs", None)
        if subs is None:
            return None, None
        try:
            gets = [e.get_wrapper_attr("get_state") for e in subs]
            sets = [e.get_wrapper_attr("set_state") for e in subs]
        except AttributeError:
            return None, None

        def set_all(states: list) -> None:
            for fn, s in zip(sets, states, strict=True):
                fn(s)

        return (lambda: [g() for g in gets]), set_all

    def save_checkpoint(self, path: str | os.PathLike) -> Path:
        """Write a resumable checkpoint directory ``path`` (model + trainer state), atomically.

        Must be called at a rollout boundary (any time outside ``collect_rollout``)."""
        path = Path(path)
        if not self.is_main:
            return path
        tensors, trainer_meta = self._trainer_state()
        tmp = path.parent / f".tmp-{path.name}"
        if tmp.exists():
            shutil.rmtree(tmp)
        save_checkpoint(tmp / TRAINER_STATE_FILE, tensors, trainer_meta)
        self.save_model(tmp / MODEL_FILE)
        if path.exists():  # re-saving the same step: swap the old directory out
            old = path.parent / f".old-{path.name}"
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
        return path

    def _trainer_state(self) -> tuple[dict[str, torch.Tensor], dict]:
        """(tensors, metadata) of ``trainer_state.safetensors``: this process's optimizer, RNG,
        rollout and env state."""
        is_dict, obs_items = _obs_items(self.next_obs)
        tensors: dict[str, torch.Tensor] = {
            "rng/torch": torch.get_rng_state(),
            "rng/trainer": self.generator.get_state(),
            "rollout/rnn_state": self.state,
            "rollout/episode_start": torch.from_numpy(self.next_episode_start.copy()),
            "rollout/autoreset": torch.from_numpy(self.autoreset.copy()),
            "rollout/ep_return": torch.from_numpy(self.ep_return.copy()),
            "rollout/ep_length": torch.from_numpy(self.ep_length.copy()),
        }
        text_obs = {}
        for k, v in obs_items.items():
            if v.dtype.kind in "USO":  # text (a mission): kept in the JSON metadata, not as a tensor
                text_obs[k] = v.tolist()
            else:
                tensors[f"rollout/obs/{k}"] = torch.from_numpy(np.ascontiguousarray(v).copy())
        opt = self.optimizer.state_dict()
        for pid, st in opt["state"].items():
            for k, v in st.items():
                if not isinstance(v, torch.Tensor):
                    v = torch.tensor(v)
                tensors[f"optim/state/{pid}/{k}"] = v
        get_env_state, _ = self._env_state_io()
        env_states = get_env_state() if get_env_state is not None else None
        trainer_meta = {
            "kind": TRAINER_STATE_KIND,
            "task": self.run_metadata.get("task"),
            "observation_spec": self.run_metadata.get("observation_spec"),
            "steps": self.global_step,
            "extra": {
                "update": self.update,
                "ppo_config": dataclasses.asdict(self.cfg),
                "autoreset_mode": self.autoreset_mode,
                "optim_param_groups": opt["param_groups"],
                "rng_numpy": _json_rng_numpy(),
                "rng_python": _json_rng_python(),
                "obs_is_dict": is_dict,
                "text_obs": text_obs,
                "env_states": env_states,
                "episode_window": self.window.state(),
                "last_stats": self.last_stats,
                "rank": self.rank,
                "world_size": self.world_size,
            },
        }
        try:
            json.dumps(trainer_meta)
        except TypeError as e:
            raise Ask4HelpError(f"env get_state() must return JSON-able data: {e}") from None
        return tensors, trainer_meta

    def _read_resume_point(self, path: Path) -> tuple[dict, dict, dict]:
        """``(trainer tensors, trainer meta, model weights)`` of checkpoint directory ``path``, every
        file and field checked; nothing of the trainer is changed yet."""
        from ask4help.validation import parse

        tensors, meta = load_checkpoint(path / TRAINER_STATE_FILE, expect_kind=TRAINER_STATE_KIND)
        weights, model_meta = load_checkpoint(
            path / MODEL_FILE, expect_kind=self.run_metadata["kind"],
            expect_observation_spec=self.run_metadata.get("observation_spec"))
        where = f"checkpoint {path / TRAINER_STATE_FILE}"
        if not isinstance(meta.get("steps"), int):
            raise CheckpointError(f"{where}: steps: missing")
        parse(TrainerStateExtra, meta.get("extra"), where, CheckpointError, "extra")
        from_dict(PPOConfig, meta["extra"]["ppo_config"], where, CheckpointError, "extra.ppo_config")
        if model_meta.get("steps") != meta.get("steps"):
            raise CheckpointError(f"checkpoint {path}: model and trainer state are from different "
                                  f"steps ({model_meta.get('steps')} vs {meta.get('steps')})")
        needed = ["rng/torch", "rng/trainer", "rollout/rnn_state", "rollout/episode_start", "rollout/autoreset",
                  "rollout/ep_return", "rollout/ep_length"]
        missing = [k for k in needed if k not in tensors]
        if missing:
            raise CheckpointError(f"{where}: tensor {missing[0]!r} is missing")
        return tensors, meta, weights

    def resume(self, path: str | os.PathLike | None = None) -> Path:
        """Load a checkpoint directory (or the newest readable one under a run dir; default
        ``out_dir``) and continue from it: ``trainer.resume(); trainer.train()``. Under a run dir,
        a newest checkpoint that is corrupt is skipped with a :class:`ResumeWarning`. Returns the
        directory used."""
        path = Path(path) if path is not None else self.out_dir
        if path is None:
            raise CheckpointError("resume() needs a path when the trainer has no out_dir")
        if (path / TRAINER_STATE_FILE).exists():
            tensors, meta, weights = self._read_resume_point(path)
        else:
            path, (tensors, meta, weights) = first_readable(checkpoint_dirs(path), self._read_resume_point, path)
        self._apply_resume_point(path, tensors, meta, weights)
        return path

    def _apply_resume_point(self, path: Path, tensors: dict, meta: dict, weights: dict) -> None:
        extra = meta["extra"]
        self._check_config(extra["ppo_config"], path)
        if extra["autoreset_mode"] != self.autoreset_mode:
            raise CheckpointError(f"checkpoint {path} was made with autoreset mode "
                                  f"{extra['autoreset_mode']}, the envs use {self.autoreset_mode}")
        try:
            self.policy.load_state_dict({k: v.to(self.device) for k, v in weights.items()})
        except RuntimeError as e:
            raise CheckpointError(f"checkpoint {path} does not fit this policy: "
                                  f"{' '.join(str(e).split())[:300]}") from None

        opt_state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith("optim/state/"):
                try:
                    pid, name = k[len("optim/state/"):].split("/", 1)
                    opt_state.setdefault(int(pid), {})[name] = v.to(self.device) if name != "step" else v
                except ValueError:
                    raise CheckpointError(f"checkpoint {path}: bad optimizer tensor name {k!r}") from None
        try:
            self.optimizer.load_state_dict({"state": opt_state,
                                            "param_groups": extra["optim_param_groups"]})
        except (ValueError, KeyError, TypeError) as e:
            raise CheckpointError(f"checkpoint {path}: optimizer state does not fit: {e}") from None
        try:
            self._load_trainer_state(path, tensors, meta)
        except (KeyError, TypeError, ValueError, IndexError, RuntimeError) as e:
            raise CheckpointError(f"checkpoint {path}: trainer state does not fit this run "
                                  f"({type(e).__name__}: {' '.join(str(e).split())[:200]})") from None

    def _load_trainer_state(self, path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        """Restore counters, episode window, rollout/env state and RNGs (not model/optimizer)."""
        extra = meta["extra"]
        self.global_step = int(meta["steps"])
        self.update = int(extra["update"])
        self.window.load_state(extra["episode_window"])
        self.last_stats = dict(extra.get("last_stats") or {})

        _, set_env_state = self._env_state_io()
        if extra["env_states"] is not None and set_env_state is not None:
            if extra["obs_is_dict"]:
                self.next_obs = {k[len("rollout/obs/"):]: v.numpy() for k, v in tensors.items()
                                 if k.startswith("rollout/obs/")}
                self.next_obs.update({k: np.array(v) for k, v in (extra.get("text_obs") or {}).items()})
            else:
                self.next_obs = tensors["rollout/obs/obs"].numpy()
            self.state = tensors["rollout/rnn_state"].to(self.device)
            self.next_episode_start = tensors["rollout/episode_start"].numpy().copy()
            self.autoreset = tensors["rollout/autoreset"].numpy().copy()
            self.ep_return = tensors["rollout/ep_return"].numpy().copy()
            self.ep_length = tensors["rollout/ep_length"].numpy().copy()
            set_env_state(extra["env_states"])
            base = self.envs.unwrapped
            if hasattr(base, "_autoreset_envs"):  # gymnasium's pending NEXT_STEP resets
                base._autoreset_envs = self.autoreset.copy()
            elif self.autoreset_mode == "NextStep" and self.autoreset.any():
                warnings.warn("resume: cannot restore the vector env's pending autoresets; "
                              "the continuation is not exact", ResumeWarning, stacklevel=2)
        else:
            warnings.warn("resume: the envs have no get_state()/set_state(); continuing with fresh "
                          "episodes (not an exact continuation)", ResumeWarning, stacklevel=2)
            self._reset_envs(seed=self.env_seed + self.update)

        torch.set_rng_state(tensors["rng/torch"])
        self.generator.set_state(tensors["rng/trainer"])
        _set_rng_numpy(extra["rng_numpy"])
        _set_rng_python(extra["rng_python"])

    def _check_config(self, saved: Mapping[str, Any], path: Path) -> None:
        now = dataclasses.asdict(self.cfg)
        must = ("num_envs", "num_steps", "seed")
        bad = [f"{k}: checkpoint {saved.get(k)!r}, now {now[k]!r}" for k in must if saved.get(k) != now[k]]
        if bad:
            raise CheckpointError(f"checkpoint {path} does not fit this PPO config ({'; '.join(bad)})")
        soft = [k for k in now if k not in must and k in saved and saved[k] != now[k]
                and k not in ("checkpoint_every", "log_every", "torch_threads")]
        if soft:
            warnings.warn(f"resume: PPO config differs from the checkpoint in {', '.join(soft)}; "
                          "the continuation is not identical to an uninterrupted run", ResumeWarning, stacklevel=3)


__all__ = [
    "PPOConfig",
    "PPOTrainer",
    "RecurrentActorCritic",
    "ResumeWarning",
    "RunConfigFile",
    "read_run_config",
    "checkpoint_dirs",
    "first_readable",
    "default_obs_to_tensor",
    "latest_checkpoint",
    "seed_everything",
]
