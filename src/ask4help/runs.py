"""A run is a value: :class:`AgentRun` (``train-agent``), :class:`HelpRun` (``train``) and
:class:`SweepRun` (``sweep`` / ``demo``).

Each command maps its flags onto a run. A training run is stored in the run directory's
``config.json`` and in every checkpoint's metadata (``extra.run``), a sweep in its
``results.json`` (``run``); :func:`ask4help.formats.run_from_dict` reads any kind back with one schema check.
``--resume DIR`` continues the saved run and :func:`refuse_differing`
refuses, in one line, any flag that says something else than the run it continues.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ask4help.config import AgentConfig, HelpSetup, PPOConfig, SweepConfig, to_dict
from ask4help.errors import Ask4HelpError


@dataclass(frozen=True)
class AgentRun:
    """Everything that defines a ``train-agent`` run."""

    task: str  # as given: a registered name or module:attribute
    ppo: PPOConfig
    # the agent's config as a dict of the task's agent config class (AgentSpec.config; the built-in
    # tasks': ask4help.config.AgentConfig), rebuilt with that class when the run starts
    agent: dict[str, Any] = field(default_factory=lambda: to_dict(AgentConfig()))
    init_from: str = ""  # the agent checkpoint whose weights it started from (as recorded); "": a fresh agent
    # the envs it trains on: the task's batched engine or its per-env envs (ask4help.help.train.ENGINES);
    # a new run takes the task's default (Task.default_engine)
    engine: Literal["batched", "reference"] = "reference"


@dataclass(frozen=True)
class HelpRun:
    """Everything that defines a ``train`` run (an Ask4Help policy for a frozen agent)."""

    task: str  # as given: a registered name or module:attribute
    ppo: PPOConfig
    setup: HelpSetup
    agent: str = ""  # as recorded: a path, shipped:NAME, or module:attribute
    agent_checksum: str = ""
    success_predictor: str = ""
    success_predictor_checksum: str | None = None
    init_from: str = ""
    # the help loop it collects with (ask4help.help.train.ENGINES); a new run takes the task's
    # default (Task.default_engine)
    engine: Literal["batched", "reference"] = "reference"
    # the batched loop looks the agent's encoder features up per observation id
    # (ask4help.agents.feature_cache); new runs: on
    feature_cache: bool = False


@dataclass(frozen=True)
class SweepRun:
    """Everything that defines a sweep (``sweep`` / ``demo``), recorded in its results.json."""

    task: str
    split: str
    agent: str  # as recorded
    policy: str
    sweep: SweepConfig
    episodes: int | None = None  # None: every episode of the split
    predictor_policy: str = ""
    success_predictor: str = ""
    budget_policy: str = ""
    ablation_policies: tuple[str, ...] = ()


KINDS: dict[str, type] = {"agent-run": AgentRun, "help-run": HelpRun, "sweep-run": SweepRun}


def run_to_dict(run: AgentRun | HelpRun) -> dict:
    kind = next(k for k, cls in KINDS.items() if isinstance(run, cls))
    return {"kind": kind, **to_dict(run)}


def value_at(run: Any, path: str) -> Any:
    """``run.a.b`` for ``path`` ``"a.b"``."""
    for part in path.split("."):
        run = getattr(run, part)
    return run


def refuse_differing(resume: Path, run: AgentRun | HelpRun, given: dict[str, tuple[str, Any, Any]]) -> None:
    """``given``: flag -> (field path in the run, the flag's value, the value it means for that
    field). One line naming every flag that says otherwise than the saved run."""
    diffs = []
    for flag, (path, shown, value) in given.items():
        saved = value_at(run, path)
        if saved != value:
            if isinstance(saved, tuple) and len(saved) > 4:
                saved = f"{len(saved)} values {min(saved):g}..{max(saved):g}"
            diffs.append(f"{flag} {shown} (the run's {path}: {saved})")
    if diffs:
        raise Ask4HelpError(
            f"--resume {resume}: the run was started otherwise: {'; '.join(diffs)}; leave these "
            "flags out to continue it as it was started"
        )


def with_checkpoint_every(run, every: int | None):
    """The run with another checkpoint interval (the one setting a resumed run may change)."""
    if every is None:
        return run
    return dataclasses.replace(run, ppo=dataclasses.replace(run.ppo, checkpoint_every=every))


__all__ = ["AgentRun", "HelpRun", "SweepRun", "refuse_differing", "run_to_dict", "value_at", "with_checkpoint_every"]
