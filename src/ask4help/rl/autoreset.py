"""One step shape for gymnasium's two autoreset modes, so the PPO loop has no branch on them.

Gymnasium vector envs end episodes in one of two ways (``envs.metadata["autoreset_mode"]``):

- **NEXT_STEP** (the default): the step that ends an episode returns its final observation; the
  *next* step only resets that env (its action is ignored, reward 0).
- **SAME_STEP**: the ending step already returns the reset observation; the final one is in
  ``infos["final_obs"]``.
- DISABLED is refused: the trainer never resets envs by hand.

:class:`AutoresetAdapter` turns both into the same :class:`Transition`:

- ``valid`` is False for a NEXT_STEP reset-only step (kept out of the loss and the statistics);
- ``episode_start`` marks the returned observations that begin an episode (the policy's
  recurrent state is zeroed before them);
- ``final_obs`` / ``final_idx``: for envs *truncated* at this step whose final observation is
  not the next one the policy acts on (SAME_STEP), that observation, so the trainer can bootstrap
  from V(final obs). Under NEXT_STEP the final observation *is* the next one, so
  ``final_idx`` is empty and the value stored for the next (invalid) step is the bootstrap.

The adapter also carries the envs' internal state for checkpoints: ``get_state`` /
``set_state`` find a JSON-able ``get_state()`` / ``set_state(state)`` pair on the vector env or
on every sub-env (through gymnasium wrappers), plus its own pending-reset flags.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ask4help.errors import Ask4HelpError


def autoreset_mode(envs) -> str:
    """``"NextStep"`` or ``"SameStep"``; a one-line error for DISABLED or a vector env without one."""
    from gymnasium.vector import AutoresetMode

    mode = envs.metadata.get("autoreset_mode")
    if mode is None:
        raise Ask4HelpError(
            "vector env metadata has no 'autoreset_mode'; build it with gymnasium "
            ">= 1.0 (SyncVectorEnv/AsyncVectorEnv) or set metadata['autoreset_mode']"
        )
    mode = AutoresetMode(mode)
    if mode == AutoresetMode.DISABLED:
        raise Ask4HelpError(
            "autoreset_mode DISABLED is not supported by PPOTrainer: use NEXT_STEP (gymnasium's default) or SAME_STEP"
        )
    return mode.value


def stack_obs(items: list[Any]) -> Any:
    """A list of per-env observations (arrays or dicts of arrays) as one batch."""
    if isinstance(items[0], Mapping):
        return {k: np.stack([np.asarray(o[k]) for o in items]) for k in items[0]}
    return np.stack([np.asarray(o) for o in items])


@dataclass
class Transition:
    """One batched env step, whatever the autoreset mode (arrays are ``(num_envs,)``)."""

    obs: Any  # what the policy acts on next
    reward: np.ndarray  # float64
    terminated: np.ndarray
    truncated: np.ndarray  # truncated and not terminated: bootstrap from V(final obs)
    valid: np.ndarray  # the action was a real env step (not a NEXT_STEP reset)
    episode_start: np.ndarray  # obs begins an episode
    final_idx: np.ndarray  # envs whose final obs is given here (SAME_STEP truncations)
    final_obs: Any | None  # their final observations, stacked (None when final_idx is empty)
    infos: dict

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class AutoresetAdapter:
    """A gymnasium vector env seen through one step shape (see the module docstring)."""

    def __init__(self, envs):
        self.envs = envs
        self.mode = autoreset_mode(envs)
        self.num_envs = envs.num_envs
        self.episode_start = np.ones(self.num_envs, dtype=bool)  # of the current observations
        self.pending = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: the next step only resets

    @property
    def valid(self) -> np.ndarray:
        """Which envs' next action is a real env step."""
        return ~self.pending

    def reset(self, seed: int | None) -> Any:
        obs, _ = self.envs.reset(seed=seed)
        self.episode_start = np.ones(self.num_envs, dtype=bool)
        self.pending = np.zeros(self.num_envs, dtype=bool)
        return obs

    def step(self, actions: np.ndarray) -> Transition:
        valid = self.valid
        obs, reward, term, trunc, infos = self.envs.step(actions)
        term, trunc = np.asarray(term, dtype=bool), np.asarray(trunc, dtype=bool)
        trunc = trunc & ~term
        done = term | trunc
        final_idx, final_obs = np.zeros(0, dtype=np.int64), None
        if self.mode == "SameStep":
            self.episode_start = done
            final_idx = np.flatnonzero(trunc)
            if len(final_idx):
                final_obs = stack_obs([infos["final_obs"][i] for i in final_idx])
        else:
            self.episode_start = self.pending  # a reset step returns a fresh episode's obs
            self.pending = done
        return Transition(
            obs,
            np.asarray(reward, dtype=np.float64),
            term,
            trunc,
            valid,
            self.episode_start.copy(),
            final_idx,
            final_obs,
            infos,
        )

    # ----------------------------------------------------------------- checkpoints
    def _state_io(self) -> tuple[Callable[[], list] | None, Callable[[list], None] | None]:
        for v in (self.envs, self.envs.unwrapped):
            if callable(getattr(v, "get_state", None)) and callable(getattr(v, "set_state", None)):
                if not getattr(v, "can_save_state", True):  # e.g. a help loop over envs without state
                    return None, None
                return (lambda v=v: list(v.get_state())), (lambda s, v=v: v.set_state(s))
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

    @property
    def can_save_state(self) -> bool:
        return self._state_io()[0] is not None

    def get_state(self) -> list | None:
        """The envs' internal states (JSON-able), or None when they offer none."""
        get, _ = self._state_io()
        return get() if get is not None else None

    def set_state(self, states: list, episode_start: np.ndarray, pending: np.ndarray) -> bool:
        """Restore the envs and this adapter's flags; False when a pending NEXT_STEP reset cannot
        be restored (the continuation is then not exact)."""
        _, set_ = self._state_io()
        if set_ is None:
            raise Ask4HelpError("these envs have no set_state()")
        set_(states)
        self.episode_start, self.pending = episode_start.copy(), pending.copy()
        base = self.envs.unwrapped
        if hasattr(base, "_autoreset_envs"):  # gymnasium's own pending NEXT_STEP resets
            base._autoreset_envs = self.pending.copy()
            return True
        return not (self.mode == "NextStep" and self.pending.any())

    def close(self) -> None:
        self.envs.close()


__all__ = ["AutoresetAdapter", "Transition", "autoreset_mode", "stack_obs"]
