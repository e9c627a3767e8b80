"""Helpers: who acts at each step of the help loop (agent = 0, expert = 1).

Every helper sees the same thing at each step, as plain inputs (not the loop object, so a helper
can run wherever the step's data comes from, a web page included): the Ask4Help observation
batch, which envs start an episode, and :class:`HelperInputs` (the agent's action logits and the
steps taken so far in each episode). The baselines follow the paper's definitions (the official
code has none of them):

* ``none``: the agent alone; ``expert``: the expert alone.
* ``nh`` Naive Helper: the expert acts with probability ``p`` at each step.

A helper that draws (Naive Helper, a sampled Ask4Help decision) draws from the episode's own
stream when the loop gives episode keys (``HelperInputs.noise_keys``, common random numbers:
:mod:`ask4help.help.noise`), else from its generator seeded at :meth:`Helper.reset`.
* ``mc`` Model Confusion (Chi et al. 2020): the expert acts when the agent's top two action
  probabilities differ by less than ``eps``.
* ``mn`` heuristic: ``M`` agent steps, then ``N`` expert steps, then the episode ends.
* ``ask4help``: the learned policy at reward configuration ``i`` (sampled decisions, as in the
  official evaluation), or, with an ask threshold ``t``, asking exactly when its ``P(expert) > t``
  (:mod:`ask4help.evaluation.operating_points`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

from ask4help.errors import Ask4HelpError, InvalidValueError, UnknownChoiceError
from ask4help.help.noise import STREAM_ASK, STREAM_NAIVE, bernoulli
from ask4help.help.terms import AGENT, EXPERT


@dataclass(frozen=True)
class HelperInputs:
    """What a helper may read at a step besides the Ask4Help observation."""

    agent_logits: torch.Tensor  # (B, A): the frozen agent's action logits for this step
    steps: np.ndarray  # (B,): steps already taken in each env's episode
    noise_keys: np.ndarray | None = None  # (B,) uint64: each episode's key for its own draws (ask4help.help.noise)

    @property
    def num_envs(self) -> int:
        return len(self.steps)

    @classmethod
    def of(cls, loop) -> HelperInputs:
        """The inputs a help loop (``HelpVectorEnv``) provides for its current step."""
        return cls(
            agent_logits=loop.agent_logits, steps=loop.episode_steps, noise_keys=getattr(loop, "noise_keys", None)
        )


class Helper(ABC):
    name: str = "helper"
    step_limit: int | None = None  # a helper may end episodes early (the M x N heuristic)
    reward_config: int = 0  # the reward configuration the help loop shows the policy (Ask4Help's reads it)

    def reset(self, num_envs: int, seed: int) -> None:  # noqa: B027 - optional
        """Start a fresh evaluation over ``num_envs`` envs."""

    @abstractmethod
    def decide(self, inputs: HelperInputs, obs: dict[str, np.ndarray], episode_start: np.ndarray) -> np.ndarray:
        """Help decisions (B,) for the current step: 0 = agent acts, 1 = expert acts."""


class NoHelp(Helper):
    name = "none"

    def decide(self, inputs, obs, episode_start):
        return np.full(inputs.num_envs, AGENT)


class ExpertOnly(Helper):
    name = "expert"

    def decide(self, inputs, obs, episode_start):
        return np.full(inputs.num_envs, EXPERT)


def _unit(flag: str, value: float) -> float:
    """``value`` if it is in [0, 1], else the one-line error naming ``flag``."""
    if not 0.0 <= value <= 1.0:
        raise InvalidValueError(f"{flag} must be in [0, 1], got {value}")
    return value


class NaiveHelper(Helper):
    name = "nh"

    def __init__(self, p: float):
        self.p = _unit("--p", p)
        self.rng = np.random.default_rng(0)

    def reset(self, num_envs, seed):
        self.rng = np.random.default_rng(seed)

    def decide(self, inputs, obs, episode_start):
        if inputs.noise_keys is not None:  # the episode's own coin (common random numbers)
            return bernoulli(self.p, inputs.noise_keys, inputs.steps, STREAM_NAIVE)
        return (self.rng.random(inputs.num_envs) < self.p).astype(np.int64)


class ModelConfusion(Helper):
    name = "mc"

    def __init__(self, eps: float):
        self.eps = _unit("--eps", eps)

    def decide(self, inputs, obs, episode_start):
        probs = torch.softmax(inputs.agent_logits.double(), -1)
        top2 = probs.topk(2, dim=-1).values
        return ((top2[:, 0] - top2[:, 1]) < self.eps).numpy().astype(np.int64)


class HeuristicMN(Helper):
    name = "mn"

    def __init__(self, m: int, n: int):
        if m < 0 or n < 0 or m + n < 1:
            raise InvalidValueError(f"--m and --n must be >= 0 with m + n >= 1, got {m} and {n}")
        self.m, self.n = m, n
        self.step_limit = m + n

    def decide(self, inputs, obs, episode_start):
        return (inputs.steps >= self.m).astype(np.int64)


class Ask4HelpHelper(Helper):
    name = "ask4help"

    def __init__(self, policy, reward_config: int, deterministic: bool = False, ask_threshold: float | None = None):
        from ask4help.evaluation.operating_points import check_threshold

        self.policy = policy.eval()
        self.reward_config = reward_config
        self.ask_threshold = None if ask_threshold is None else check_threshold(ask_threshold)
        self.deterministic = deterministic or self.ask_threshold is not None

    def reset(self, num_envs, seed):
        self.state = self.policy.initial_state(num_envs)
        self.gen = torch.Generator().manual_seed(seed)

    def decide(self, inputs, obs, episode_start):
        tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
        crn = inputs.noise_keys is not None and not self.deterministic
        ask, p_expert, self.state = self.policy.decide(
            tensors, self.state, torch.as_tensor(episode_start), self.deterministic or crn, self.gen
        )
        if self.ask_threshold is not None:
            return (p_expert > self.ask_threshold).numpy().astype(np.int64)
        if crn:  # the decision drawn from the episode's own stream (common random numbers)
            return bernoulli(p_expert.numpy(), inputs.noise_keys, inputs.steps, STREAM_ASK)
        return ask.numpy().astype(np.int64)


def ask4help_at(policy, label) -> Ask4HelpHelper:
    """The Ask4Help helper at an operating point's label (``i`` or ``"i@t"``)."""
    from ask4help.evaluation.operating_points import parse_point

    i, t = parse_point(label)
    return Ask4HelpHelper(policy, i, ask_threshold=t)


# --------------------------------------------------------------------------- by name, as the commands give them
HELPERS = ("ask4help", "none", "expert", "nh", "mc", "mn")
EXPERTS = ("shortest-path", "corrupted")  # the task's own expert (ObjectNav's: shortest paths), or CE-eps


def make_helper(name: str, p, eps, m, n, policy, reward_config, ask_threshold: float | None = None) -> Helper:
    """The helper ``name`` (:data:`HELPERS`) with its flags' values (None where not given)."""

    def need(flag, value):
        if value is None:
            raise Ask4HelpError(f"--helper {name} needs {flag}")
        return value

    if name == "none":
        return NoHelp()
    if name == "expert":
        return ExpertOnly()
    if name == "nh":
        return NaiveHelper(need("--p", p))
    if name == "mc":
        return ModelConfusion(need("--eps", eps))
    if name == "mn":
        return HeuristicMN(need("--m", m), need("--n", n))
    if name == "ask4help":
        return Ask4HelpHelper(policy, reward_config, ask_threshold=ask_threshold)
    raise UnknownChoiceError("helper", name, HELPERS)


def make_expert(name: str, eps: float | None, seed: int, task):
    """The expert ``name`` of the :class:`ask4help.Task` ``task``: its own (``shortest-path``), or CE-eps
    (``corrupted``, with ``eps``)."""
    if name == "shortest-path":
        if eps is not None:
            raise Ask4HelpError("--expert-eps needs --expert corrupted")
        return task.make_expert()
    if name == "corrupted":
        if eps is None:
            raise Ask4HelpError("--expert corrupted needs --expert-eps F (e.g. 0.2)")
        return task.corrupted_expert(eps, seed=seed)
    raise UnknownChoiceError("expert", name, EXPERTS)
