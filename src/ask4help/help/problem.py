"""The problem a help run works on, resolved once: the task, the help setup, the frozen agent and how the loop runs.

A command resolves its flags into one :class:`HelpProblem` at the edge (the task by name or
``module:attribute``, the agent and success predictor from their checkpoints) and hands it down:
:func:`ask4help.help.train.make_help_env`, :func:`ask4help.evaluation.evaluate.run_helper`,
:func:`ask4help.evaluation.calibration.calibrate`, the oracle, the sweep and the episode stepper all
take it, so none of them looks the task up again by name. It is a plain frozen value: a variant
(another expert, episode noise, a step limit) is ``dataclasses.replace(problem, ...)`` or (a step limit)
:meth:`HelpProblem.with_step_limit`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from ask4help.agents.base import FrozenAgent
from ask4help.config import HelpSetup
from ask4help.errors import Ask4HelpError
from ask4help.experts.base import Expert
from ask4help.help.terms import AGENT_NOISE
from ask4help.tasks import Task


@dataclass(frozen=True)
class HelpProblem:
    """``task`` and ``setup`` (whose ``task`` names it), the frozen ``agent``; ``expert`` None: the
    task's own; ``success_predictor``: the frozen predictor where the setup observes it; ``agent_noise``:
    ``episode`` (common random numbers, every evaluation: each episode's draws its own,
    :mod:`ask4help.help.noise`) or ``batch`` (one generator for the loop's agent draws, training);
    ``device``: where the batched loop runs the agent."""

    task: Task
    setup: HelpSetup
    agent: FrozenAgent
    expert: Expert | None = None
    success_predictor: Any = None
    agent_noise: str = "episode"
    device: str = "cpu"

    def __post_init__(self):
        if self.setup.task != self.task.name:
            raise Ask4HelpError(f"the help setup is for task {self.setup.task!r}, not {self.task.name!r}")
        if self.agent_noise not in AGENT_NOISE:
            raise Ask4HelpError(f"unknown agent noise {self.agent_noise!r}; expected one of: {', '.join(AGENT_NOISE)}")

    def with_step_limit(self, step_limit: int | None) -> HelpProblem:
        """The same problem whose loop stops each episode after ``step_limit`` steps (None: as set up)."""
        if step_limit is None:
            return self
        return replace(self, setup=replace(self.setup, loop=replace(self.setup.loop, step_limit=step_limit)))


__all__ = ["HelpProblem"]
