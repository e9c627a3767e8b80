"""Rollout storage for recurrent PPO and generalised advantage estimation (GAE).

Everything is time-major: ``(T, B, ...)`` with T = rollout length, B = number of envs.

Per step ``t`` the buffer holds the observation the policy acted on (``obs[t]``), whether that
observation starts an episode (``episode_start[t]``), the action, its log-prob, the value
estimate, and the result of the transition: ``rewards[t]``, ``terminated[t]``, ``truncated[t]``.

``valid[t]`` is 0 for transitions that are not real environment steps: under gymnasium's
NEXT_STEP autoreset, the step after a done only resets the env (the action is ignored, reward
0); it is excluded from the loss and advantage normalisation, and GAE never crosses it because the
done before it cuts the chain.

``final_values[t]`` is the value of the final observation of an episode that was TRUNCATED at
step t (time limit): truncation bootstraps from it, termination bootstraps from 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch


@dataclass
class RolloutBuffer:
    obs: dict[str, torch.Tensor]
    episode_start: torch.Tensor  # (T, B) bool
    actions: torch.Tensor  # (T, B) long
    logprobs: torch.Tensor  # (T, B)
    values: torch.Tensor  # (T, B)
    rewards: torch.Tensor  # (T, B)
    terminated: torch.Tensor  # (T, B) bool
    truncated: torch.Tensor  # (T, B) bool
    valid: torch.Tensor  # (T, B) bool
    final_values: torch.Tensor  # (T, B), used where truncated & ~terminated
    initial_state: torch.Tensor  # (L, B, H): recurrent state before obs[0]
    advantages: torch.Tensor | None = field(default=None)
    returns: torch.Tensor | None = field(default=None)
    # advantages already normalised over the whole rollout (PPOConfig.adv_norm_key), or None
    normalized_advantages: torch.Tensor | None = field(default=None)
    # (T, L, B, H): the recurrent state before obs[t] (before its episode-start reset), stored when
    # the update replays chunks (PPOConfig.seq_len); None otherwise
    states: torch.Tensor | None = field(default=None)

    @classmethod
    def empty(
        cls,
        num_steps: int,
        num_envs: int,
        obs_example: dict[str, torch.Tensor],
        initial_state: torch.Tensor,
        device: torch.device | str = "cpu",
        store_states: bool = False,
    ) -> RolloutBuffer:
        """Allocate a buffer; ``obs_example`` holds one batch ``(B, ...)`` per key (dtype kept).
        ``store_states`` also allocates ``states`` (the recurrent state before every step)."""
        T, B = num_steps, num_envs

        def z(dtype=torch.float32):
            return torch.zeros((T, B), dtype=dtype, device=device)

        return cls(
            obs={k: torch.zeros((T, *v.shape), dtype=v.dtype, device=device) for k, v in obs_example.items()},
            episode_start=z(torch.bool),
            actions=z(torch.long),
            logprobs=z(),
            values=z(),
            rewards=z(),
            terminated=z(torch.bool),
            truncated=z(torch.bool),
            valid=z(torch.bool),
            final_values=z(),
            initial_state=initial_state.detach().clone(),
            states=(
                torch.zeros((T, *initial_state.shape), dtype=initial_state.dtype, device=device)
                if store_states
                else None
            ),
        )

    def chunked(self, seq_len: int) -> RolloutBuffer:
        """The same transitions as ``C = T / seq_len`` chunks per env: a buffer of ``seq_len`` steps
        and ``C * B`` sequences (chunk-major: sequence ``c * B + b`` is env ``b``'s steps
        ``c * seq_len ...``), each starting from the stored recurrent state before its first step.
        Needs ``states`` and the advantages (call after :meth:`compute_gae`)."""
        T = self.num_steps
        if self.states is None or T % seq_len:
            raise ValueError(f"chunked({seq_len}) needs stored states and a rollout length ({T}) it divides")
        C = T // seq_len

        def cut(x: torch.Tensor | None) -> torch.Tensor | None:
            if x is None:
                return None
            B, rest = x.shape[1], x.shape[2:]
            return x.reshape(C, seq_len, B, *rest).transpose(0, 1).reshape(seq_len, C * B, *rest)

        L, B, H = self.initial_state.shape
        start = self.states[::seq_len]  # (C, L, B, H)
        return RolloutBuffer(
            obs={k: cut(v) for k, v in self.obs.items()},
            episode_start=cut(self.episode_start),
            actions=cut(self.actions),
            logprobs=cut(self.logprobs),
            values=cut(self.values),
            rewards=cut(self.rewards),
            terminated=cut(self.terminated),
            truncated=cut(self.truncated),
            valid=cut(self.valid),
            final_values=cut(self.final_values),
            initial_state=start.permute(1, 0, 2, 3).reshape(L, C * B, H),
            advantages=cut(self.advantages),
            returns=cut(self.returns),
            normalized_advantages=cut(self.normalized_advantages),
        )

    @property
    def num_steps(self) -> int:
        return self.rewards.shape[0]

    def compute_gae(
        self, last_value: torch.Tensor, gamma: float, gae_lambda: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fill and return ``(advantages, returns)``; ``last_value`` (B,) is V(obs after step T-1).

        delta_t = r_t + gamma * next_v_t - V(s_t), with next_v_t = 0 after a termination,
        ``final_values[t]`` after a truncation and V(s_{t+1}) otherwise;
        A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}.
        """
        T = self.num_steps
        done = self.terminated | self.truncated
        adv = torch.zeros_like(self.rewards)
        next_adv = torch.zeros_like(last_value)
        for t in reversed(range(T)):
            next_v = last_value if t == T - 1 else self.values[t + 1]
            next_v = torch.where(self.truncated[t], self.final_values[t], next_v)
            next_v = torch.where(self.terminated[t], torch.zeros_like(next_v), next_v)
            delta = self.rewards[t] + gamma * next_v - self.values[t]
            next_adv = delta + gamma * gae_lambda * (~done[t]).to(delta.dtype) * next_adv
            adv[t] = next_adv
        self.advantages = adv
        self.returns = adv + self.values
        return self.advantages, self.returns


def _identity(t: torch.Tensor) -> torch.Tensor:
    return t


def masked_moments(
    x: torch.Tensor, mask: torch.Tensor, all_sum: Callable[[torch.Tensor], torch.Tensor] = _identity
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and (n - 1) standard deviation of ``x`` over the entries where ``mask`` holds;
    ``all_sum`` sums the sufficient statistics over ranks (DD-PPO: the moments of every rank's
    entries; the identity for one process)."""
    m = mask.to(x.dtype)
    total, n = all_sum(torch.stack([(x * m).sum(), m.sum()]))
    mean = total / n.clamp(min=1)
    std = (all_sum(((x - mean) ** 2 * m).sum()) / (n - 1).clamp(min=1)).sqrt()
    return mean, std


def group_normalized(
    x: torch.Tensor,
    groups: torch.Tensor,
    mask: torch.Tensor,
    min_count: int = 32,
    eps: float = 1e-8,
    all_sum: Callable[[torch.Tensor], torch.Tensor] = _identity,
    num_groups: int | None = None,
) -> torch.Tensor:
    """``(x - mean_g) / std_g`` per group id ``g`` (a non-negative integer tensor shaped like
    ``x``), over the entries where ``mask`` holds; groups with fewer than ``min_count`` of them use
    the statistics of all masked entries. Entries outside ``mask`` come back unchanged.
    ``all_sum`` and ``num_groups`` (the same on every rank) make the statistics global in DD-PPO."""
    m = mask.to(x.dtype).flatten()
    g = groups.long().flatten()
    xf = x.flatten()
    n_groups = num_groups if num_groups is not None else (int(g.max()) + 1 if g.numel() else 1)
    count = torch.zeros(n_groups, dtype=x.dtype, device=x.device).index_add_(0, g, m)
    total = torch.zeros_like(count).index_add_(0, g, xf * m)
    sq = torch.zeros_like(count).index_add_(0, g, xf * xf * m)
    count, total, sq = all_sum(torch.stack([count, total, sq]))
    mean_all, std_all = masked_moments(xf, m, all_sum)
    mean_g = total / count.clamp(min=1)
    std_g = ((sq - count * mean_g**2).clamp(min=0) / (count - 1).clamp(min=1)).sqrt()
    enough = count >= max(min_count, 2)
    mean = torch.where(enough, mean_g, mean_all)[g]
    std = torch.where(enough, std_g, std_all)[g]
    out = torch.where(m > 0, (xf - mean) / (std + eps), xf)
    return out.view_as(x)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


__all__ = ["RolloutBuffer", "group_normalized", "masked_mean", "masked_moments"]
