"""The math of one PPO update over a :class:`~ask4help.rl.buffer.RolloutBuffer` (what
:meth:`ask4help.rl.ppo.PPOTrainer.ppo_update` loops over): the clipped loss of one minibatch of
sequences, the chunks' recurrent states under the current weights, the critic's explained variance."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.distributions import Categorical

from ask4help.config import PPOConfig
from ask4help.rl.buffer import RolloutBuffer, masked_mean, masked_moments


def minibatch_loss(
    policy: nn.Module,
    buf: RolloutBuffer,
    mb: torch.Tensor,
    cfg: PPOConfig,
    all_sum: Callable[[torch.Tensor], torch.Tensor],
) -> tuple[torch.Tensor, dict[str, float]]:
    """``(loss, its parts)`` of the sequences ``mb`` of ``buf`` replayed through ``policy`` from
    their initial states: clipped policy loss, (optionally clipped) value loss, entropy bonus.
    ``all_sum`` sums over the ranks (the minibatch's advantage moments, unless ``buf`` holds
    advantages normalised per group)."""
    logits, values, _ = policy(
        {k: v[:, mb] for k, v in buf.obs.items()}, buf.initial_state[:, mb], buf.episode_start[:, mb]
    )
    mask = buf.valid[:, mb]
    dist = Categorical(logits=logits, validate_args=False)
    logratio = dist.log_prob(buf.actions[:, mb]) - buf.logprobs[:, mb]
    ratio = logratio.exp()
    with torch.no_grad():
        approx_kl = masked_mean((ratio - 1) - logratio, mask)
        clipfrac = masked_mean(((ratio - 1).abs() > cfg.clip_coef).float(), mask)
    if buf.normalized_advantages is not None:  # normalised per group over the whole rollout
        adv = buf.normalized_advantages[:, mb]
    else:
        adv = buf.advantages[:, mb]
        if cfg.norm_adv:  # over this minibatch of every rank
            mean, std = masked_moments(adv, mask, all_sum)
            adv = (adv - mean) / (std + 1e-8)
    pg_loss = masked_mean(torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)), mask)
    ret, old_v = buf.returns[:, mb], buf.values[:, mb]
    v_err = (values - ret) ** 2
    if cfg.clip_vloss:
        v_err = torch.max(v_err, (old_v + (values - old_v).clamp(-cfg.clip_coef, cfg.clip_coef) - ret) ** 2)
    v_loss = 0.5 * masked_mean(v_err, mask)
    entropy = masked_mean(dist.entropy(), mask)
    loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
    return loss, {
        "policy_loss": pg_loss.item(),
        "value_loss": v_loss.item(),
        "entropy": entropy.item(),
        "approx_kl": approx_kl.item(),
        "clipfrac": clipfrac.item(),
    }


@torch.no_grad()
def chunk_states(policy: nn.Module, buf: RolloutBuffer, seq_len: int) -> torch.Tensor:
    """The recurrent state before each ``seq_len`` chunk of the rollout under ``policy``'s CURRENT
    weights (``(L, C * B, H)``, chunk-major as :meth:`RolloutBuffer.chunked`): the rollout
    replayed chunk by chunk from its initial state."""
    h, states = buf.initial_state, []
    for a in range(0, buf.num_steps, seq_len):
        states.append(h)
        _, _, h = policy({k: v[a : a + seq_len] for k, v in buf.obs.items()}, h, buf.episode_start[a : a + seq_len])
    return torch.cat(states, dim=1)


def explained_variance(buf: RolloutBuffer) -> float:
    """``1 - Var(returns - values) / Var(returns)`` over the valid steps (NaN when the returns do not vary)."""
    y, v = buf.returns[buf.valid], buf.values[buf.valid]
    var_y = torch.var(y) if y.numel() > 1 else torch.tensor(0.0)
    return float("nan") if var_y == 0 else float(1 - torch.var(y - v) / var_y)


__all__ = ["chunk_states", "explained_variance", "minibatch_loss"]
