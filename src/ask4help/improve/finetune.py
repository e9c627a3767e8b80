"""Fine-tune the agent on the help it received (HG-DAgger), with a guard against forgetting.

The recorded episodes are replayed through the agent from their first observation, its recurrent
state carried along the episode exactly as in deployment (the agent reads observations only, so a
step the expert took reaches it as one of its own), and the loss of a step is

* cross-entropy to the expert's action where the expert acted (HG-DAgger: the labels are the
  interventions, Kelly et al. 2019);
* ``kl_weight`` x KL(previous agent || agent) where the agent acted: what it did without needing help
  stays as it was (the previous round's agent is the reference), except on the
  ``pre_request_window`` agent steps just before a request (Sirius, Liu et al. 2023: the behaviour
  that led to the intervention is not the behaviour to keep).

Episodes are padded into minibatches of whole episodes (``minibatch_episodes``); the steps past an
episode's end are masked out. Built-in agents (:class:`~ask4help.agents.gru_actor_critic.GRUActorCritic`)
run each minibatch as one sequence forward (their PPO interface); any other torch
:class:`~ask4help.agents.base.FrozenAgent` step by step through ``step``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ask4help.agents.base import FrozenAgent, freeze
from ask4help.config import FinetuneConfig
from ask4help.errors import Ask4HelpError
from ask4help.help.terms import _default_obs_to_tensor
from ask4help.improve.dataset import RecordedEpisode
from ask4help.rl.torch_helpers import seed_everything

_ENCODER_FREE = ("gru", "actor")  # what freeze_encoder keeps training in a built-in agent


def step_weights(episode: RecordedEpisode, cfg: FinetuneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per step: the imitation weight (1 where the expert acted) and the KL weight (``kl_weight`` on
    the agent's steps, 0 on the ``pre_request_window`` agent steps before each request)."""
    expert = episode.expert_acted.astype(bool)
    keep = ~expert
    starts = np.flatnonzero(expert & ~np.concatenate([[False], expert[:-1]]))  # where a span of help begins
    for s in starts.tolist():
        keep[max(0, s - cfg.pre_request_window) : s] = False
    return expert.astype(np.float32), keep.astype(np.float32) * cfg.kl_weight


def _batch(episodes: Sequence[RecordedEpisode], to_tensor: Callable, cfg: FinetuneConfig):
    """Padded (T, B) tensors of a minibatch: observations, episode starts, labels, weights."""
    T, B = max(e.length for e in episodes), len(episodes)
    obs = {}
    for k in episodes[0].obs:
        first = episodes[0].obs[k]
        arr = np.zeros((T, B, *first.shape[1:]), dtype=first.dtype)
        for b, e in enumerate(episodes):
            arr[: e.length, b] = e.obs[k]
        obs[k] = arr
    labels = np.zeros((T, B), dtype=np.int64)
    w_ce, w_kl = np.zeros((T, B), np.float32), np.zeros((T, B), np.float32)
    for b, e in enumerate(episodes):
        labels[: e.length, b] = np.maximum(e.expert_action, 0)
        w_ce[: e.length, b], w_kl[: e.length, b] = step_weights(e, cfg)
    flat = to_tensor({k: v.reshape(T * B, *v.shape[2:]) for k, v in obs.items()})
    tensors = {k: v.reshape(T, B, *v.shape[1:]) for k, v in flat.items()}
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    return tensors, starts, torch.as_tensor(labels), torch.as_tensor(w_ce), torch.as_tensor(w_kl)


def sequence_logits(agent: FrozenAgent, obs: dict, starts: torch.Tensor) -> torch.Tensor:
    """The agent's logits (T, B, A) along padded episodes, from a fresh recurrent state."""
    from ask4help.agents.gru_actor_critic import GRUActorCritic

    T, B = starts.shape
    state = agent.initial_state(B)
    if isinstance(agent, GRUActorCritic):
        logits, _, _ = agent(obs, state, starts)
        return logits
    out = []
    for t in range(T):
        step = agent.step({k: v[t] for k, v in obs.items()}, state, starts[t])
        state = step.state
        out.append(step.logits)
    return torch.stack(out)


@torch.no_grad()
def _reference_log_probs(reference, episodes, to_tensor, cfg: FinetuneConfig) -> list[torch.Tensor]:
    """The reference agent's log-probabilities (T_e, A) along each episode."""
    out = []
    for start in range(0, len(episodes), cfg.minibatch_episodes):
        chunk = episodes[start : start + cfg.minibatch_episodes]
        obs, starts, *_ = _batch(chunk, to_tensor, cfg)
        logp = torch.log_softmax(sequence_logits(reference, obs, starts), -1)
        out.extend(logp[: e.length, b].clone() for b, e in enumerate(chunk))
    return out


def _padded(per_episode: list[torch.Tensor], T: int) -> torch.Tensor:
    """(T, B, A) from per-episode (T_e, A) tensors, zero past each episode's end."""
    out = torch.zeros(T, len(per_episode), per_episode[0].shape[-1])
    for b, x in enumerate(per_episode):
        out[: x.shape[0], b] = x
    return out


def _trainable(agent: FrozenAgent, cfg: FinetuneConfig) -> list[torch.nn.Parameter]:
    from ask4help.agents.gru_actor_critic import GRUActorCritic

    agent.requires_grad_(True)
    if cfg.freeze_encoder:
        if not isinstance(agent, GRUActorCritic):
            raise Ask4HelpError("--freeze-encoder needs a built-in agent (a GRUActorCritic: its GRU and actor train)")
        for name, p in agent.named_parameters():
            p.requires_grad_(name.split(".")[0] in _ENCODER_FREE)
    params = [p for p in agent.parameters() if p.requires_grad]
    if not params:
        raise Ask4HelpError("the agent has no parameters to fine-tune")
    return params


def finetune_agent(
    previous: FrozenAgent,
    episodes: Sequence[RecordedEpisode],
    cfg: FinetuneConfig,
    seed: int = 0,
    obs_to_tensor: Callable | None = None,
) -> tuple[FrozenAgent, dict]:
    """A copy of ``previous`` fine-tuned on ``episodes`` (``previous`` is unchanged and is the KL
    reference); returns it frozen, and the last epoch's statistics."""
    labelled = sum(e.labels for e in episodes)
    if labelled == 0:
        raise Ask4HelpError("the recorded episodes hold no expert step to learn from")
    seed_everything(seed)
    to_tensor = obs_to_tensor or _default_obs_to_tensor
    reference = freeze(previous)
    agent = copy.deepcopy(previous).train()
    params = _trainable(agent, cfg)
    opt = torch.optim.Adam(params, lr=cfg.lr)
    rng = np.random.default_rng([seed, 38])
    order = np.arange(len(episodes))
    reference_logp = _reference_log_probs(reference, episodes, to_tensor, cfg)  # once: it does not change
    stats: dict = {}
    for _ in range(cfg.epochs):
        rng.shuffle(order)
        sums = {"ce": 0.0, "kl": 0.0, "hits": 0.0, "labels": 0.0, "own": 0.0}
        for start in range(0, len(order), cfg.minibatch_episodes):
            chunk = [episodes[i] for i in order[start : start + cfg.minibatch_episodes]]
            obs, starts, labels, w_ce, w_kl = _batch(chunk, to_tensor, cfg)
            ref = _padded([reference_logp[i] for i in order[start : start + cfg.minibatch_episodes]], starts.shape[0])
            logp = torch.log_softmax(sequence_logits(agent, obs, starts), -1)
            ce = -(logp.gather(-1, labels.unsqueeze(-1)).squeeze(-1) * w_ce).sum()
            kl = ((ref.exp() * (ref - logp)).sum(-1) * w_kl).sum()
            n_ce, n_kl = float(w_ce.sum()), float((w_kl > 0).sum())
            loss = ce / max(n_ce, 1.0) + kl / max(n_kl, 1.0)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            opt.step()
            with torch.no_grad():
                sums["hits"] += float(((logp.argmax(-1) == labels).float() * w_ce).sum())
            sums["ce"] += ce.item()
            sums["kl"] += kl.item()
            sums["labels"] += n_ce
            sums["own"] += n_kl
        stats = {
            "imitation_loss": sums["ce"] / max(sums["labels"], 1.0),
            "label_accuracy": sums["hits"] / max(sums["labels"], 1.0),
            "kl_to_previous": sums["kl"] / max(sums["own"], 1.0),
            "labels": int(sums["labels"]),
            "kept_steps": int(sums["own"]),
            "episodes": len(episodes),
        }
    return freeze(agent), stats


__all__ = ["finetune_agent", "sequence_logits", "step_weights"]
