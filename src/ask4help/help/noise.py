"""Common random numbers: every random draw of an evaluation episode is that episode's own.

An evaluation compares methods (Ask4Help at each operating point, Naive Helper, Model Confusion,
M x N, the oracle, a person) on the same episodes. With common random numbers each episode is
also played with the *same draws* by every method: the agent's sampled actions, a sampled help
decision, Naive Helper's coin and a corrupted expert's noise are functions of

    (evaluation seed, split, the episode's identity, the step, the stream, the index)

and of nothing else, so an episode's result does not depend on which episodes run beside it, on
``--envs``, ``--workers``, the engine or (for the agent's draws) the method. The agent alone is
then exactly the oracle with no rescues, and two methods differ on an episode only where their
decisions differ.

An episode's identity is its ``episode_id`` where it has one (the built-in tasks' episodes), else
its value (drawn episodes are reset seeds); a user's episode object whose ``repr`` is not a value
(``<... at 0x...>``) falls back to its place in the list. A list that holds the same episode twice
plays it twice with the same draws. Episodes a loop draws itself (training, no list) are keyed by
their place: env ``i``'s ``k``-th episode is ``i + k * num_envs``.

Why written here and not taken from numpy or torch: their generators are sequential streams (one
state per generator), so per-episode draws need one generator per env, re-seeded per episode and
advanced one call per env per step. A counter-based generator (the idea of Random123's Philox and
JAX's ``threefry``: a draw is a hash of its coordinates) gives any draw directly from its
coordinates, vectorised over a batch of envs at any step, with nothing to store. The hash is
SplitMix64's finalizer (Steele, Lea & Flood 2014), integer arithmetic only, so a draw is the same
on every machine.
"""

from __future__ import annotations

import hashlib

import numpy as np

# the streams: one per kind of draw, so the agent's draws do not move when a helper draws too
STREAM_AGENT = 1  # the frozen agent's sampled action
STREAM_ASK = 2  # a sampled (unthresholded) Ask4Help decision
STREAM_NAIVE = 3  # Naive Helper's coin
STREAM_EXPERT = 4  # a stochastic expert's seed for the episode (e.g. the corrupted expert CE-eps)

_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finalizer, elementwise on uint64 (wrapping arithmetic)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def episode_identity(episode, index: int) -> str:
    """What keys an episode's draws: its ``episode_id``, its value, or (a ``repr`` that is an
    address) ``#index``, its place in the list."""
    eid = getattr(episode, "episode_id", None)
    if eid is not None:
        return f"id:{eid}"
    text = repr(episode)
    if " at 0x" in text:
        return f"#{index}"
    return f"v:{text}"


def episode_key(seed: int, split: str, identity: str) -> int:
    """The 64-bit key of an episode's draws under evaluation seed ``seed`` (a repeat is another seed)."""
    digest = hashlib.blake2b(f"{int(seed)}\x00{split}\x00{identity}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def uniforms(keys: np.ndarray, steps: np.ndarray, stream: int, n: int = 1) -> np.ndarray:
    """(B, n) float64 draws in (0, 1): row ``b``'s draws at step ``steps[b]`` of the episode keyed
    ``keys[b]``, in ``stream``; a draw depends on those coordinates only."""
    keys = np.asarray(keys, dtype=np.uint64).reshape(-1, 1)
    steps = np.asarray(steps, dtype=np.uint64).reshape(-1, 1)
    cols = np.arange(n, dtype=np.uint64).reshape(1, -1)
    counter = (steps << np.uint64(20)) + (np.uint64(stream) << np.uint64(12)) + cols
    bits = _mix(keys + _mix(counter + _GOLDEN) * _GOLDEN)
    return ((bits >> _S11).astype(np.float64) + 0.5) * 2.0**-53


def sample_actions(probs: np.ndarray, keys: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(B,) actions drawn from the rows of ``probs`` (B, A) with the agent's stream: the
    exponential race ``argmax_a p_a / E_a`` with ``E_a = -log U_a`` (an exact sample of ``p``)."""
    exp = -np.log(uniforms(keys, steps, STREAM_AGENT, probs.shape[1]))
    return np.argmax(probs / exp, axis=1).astype(np.int64)


def bernoulli(p: np.ndarray | float, keys: np.ndarray, steps: np.ndarray, stream: int) -> np.ndarray:
    """(B,) int64 decisions, 1 with probability ``p`` (per row or one for all), from ``stream``."""
    return (uniforms(keys, steps, stream)[:, 0] < np.asarray(p, dtype=np.float64)).astype(np.int64)


def stream_seed(key: int, stream: int) -> int:
    """A 63-bit seed for a generator of the episode keyed ``key`` in ``stream`` (an expert's own RNG)."""
    return int(_mix(np.array([key], dtype=np.uint64) ^ _mix(np.array([stream], dtype=np.uint64)))[0]) >> 1


__all__ = [
    "STREAM_AGENT",
    "STREAM_ASK",
    "STREAM_EXPERT",
    "STREAM_NAIVE",
    "bernoulli",
    "episode_identity",
    "episode_key",
    "sample_actions",
    "stream_seed",
    "uniforms",
]
