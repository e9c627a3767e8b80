"""Loading Ask4Help policy checkpoints, checked against the task and the frozen agent."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ask4help.agents.base import FrozenAgent, weights_checksum
from ask4help.checkpoint import load_checkpoint
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.problem import HelpProblem
from ask4help.help.train import POLICY_KIND, TRAIN_SPLIT, HelpSetup, make_help_env, setup_from_meta
from ask4help.tasks import Task


def load_help_policy(path: str | Path, task: Task, agent: FrozenAgent, success_predictor=None):
    """``(policy, setup, meta)`` for an Ask4Help checkpoint made for ``task`` and ``agent``."""
    state, meta = load_checkpoint(path, expect_kind=POLICY_KIND, expect_task=task.name)
    expected = (meta.get("extra") or {}).get("agent_checksum")
    if expected and expected != weights_checksum(agent):
        recorded = (meta.get("extra") or {}).get("agent")
        raise CheckpointError(
            f"policy {path} was trained for another frozen agent (weights checksum {expected[:12]}..., "
            f"this agent {weights_checksum(agent)[:12]}...); pass the --agent it was trained with"
            + (f" (it records --agent {recorded})" if recorded else "")
        )
    setup: HelpSetup = setup_from_meta(meta, f"policy {path}")
    uses_predictor = setup.policy.success_prob_repeat > 0
    if uses_predictor and success_predictor is None:
        raise CheckpointError(f"policy {path} reads a success predictor: pass --success-predictor")
    problem = HelpProblem(task, setup, agent, success_predictor=success_predictor if uses_predictor else None)
    probe = make_help_env(problem, TRAIN_SPLIT, 1)
    policy = Ask4HelpPolicy(probe.single_observation_space, setup.policy)
    try:
        policy.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"policy {path} does not fit ({' '.join(str(e).split())[:200]})") from None
    policy.eval().requires_grad_(False)
    return policy, setup, meta


def default_policy_path(task) -> Path | None:
    """Where the :class:`ask4help.Task` ``task``'s shipped Ask4Help policy lives (None when it names none;
    the file may be missing)."""
    from ask4help.shipped import shipped_checkpoint

    name = task.report.shipped.get("policy")
    return shipped_checkpoint(name) if name else None


def default_agent_path(task) -> Path | None:
    """Where ``task``'s shipped agent checkpoint lives (None when it names none; the file may be missing)."""
    from ask4help.shipped import shipped_checkpoint

    name = task.report.shipped.get("agent")
    return shipped_checkpoint(name) if name else None


def recorded_agent(task: Task, policy: str | Path) -> Path | None:
    """The frozen agent the Ask4Help policy checkpoint ``policy`` records (``extra.agent``, as
    ``train`` wrote it: a path as given, ``shipped:NAME`` or ``module:attribute``) as the path or
    reference to load; None when it records none. The checkpoint is checked first to be a policy of
    ``task`` (the one line names the task reference it records, to pass as ``--task``)."""
    from ask4help.checkpoint import check_meta, read_checkpoint_meta
    from ask4help.shipped import resolve_recorded

    policy = resolve_recorded(str(policy))  # shipped:NAME too (train --init-from)
    meta = read_checkpoint_meta(policy)
    check_meta(meta, policy, expect_kind=POLICY_KIND, expect_task=task.name)
    recorded = str((meta.get("extra") or {}).get("agent") or "")
    if not recorded or recorded == "untrained":
        return None
    path = resolve_recorded(recorded)
    if ":" in recorded and not recorded.startswith("shipped:") and not path.exists():
        return path  # module:attribute
    if not path.exists():
        raise Ask4HelpError(f"policy {policy} records its agent as {recorded}, which is not here; pass --agent")
    return path


def load_agent_or_default(task, path: Path | None, allow_random: bool = False, policy: Path | None = None):
    """``(frozen agent, path used as recorded in metadata)`` for the :class:`ask4help.Task` ``task``:
    ``path`` is a checkpoint of the task's built-in agent or ``module:attribute``; when None, the
    agent the Ask4Help policy checkpoint ``policy`` records (:func:`recorded_agent`), else the
    shipped agent. With ``allow_random`` (the expert-only helper never executes the agent's actions) a
    missing shipped agent falls back to an untrained one."""
    from ask4help.agents.base import freeze
    from ask4help.agents.registry import load_agent
    from ask4help.shipped import record_path

    env = task.env("val")
    if path is None and policy is not None:
        path = recorded_agent(task, policy)
    if path is None:
        path = default_agent_path(task)
        if path is None or not path.exists():
            if allow_random and task.agent is not None:
                return freeze(task.new_agent(env)), "untrained"
            raise Ask4HelpError(
                f"no shipped agent for task {task.name!r}; pass --agent PATH (see ask4help "
                "train-agent) or --agent module:attribute"
            )
    return load_agent(path, task, env), record_path(path)


def load_policy_or_default(task, path: Path | None, agent: FrozenAgent, success_predictor=None):
    """``(policy, setup, meta)``: the Ask4Help checkpoint ``path`` made for ``task`` and ``agent``, or the
    task's shipped one when None."""
    if path is None:
        path = default_policy_path(task)
        if path is None or not path.exists():
            raise Ask4HelpError(
                f"no shipped Ask4Help policy for task {task.name!r}; pass --policy PATH (see ask4help train)"
            )
    return load_help_policy(path, task, agent, success_predictor)


def load_predictor(task: Task, path: Path | None, agent: FrozenAgent):
    """The frozen success predictor in ``path`` made for ``task``'s ``agent`` (None when no path)."""
    if path is None:
        return None
    from ask4help.help.success_predictor import load_success_predictor

    return load_success_predictor(path, task.name, agent.belief_size)


@dataclass(frozen=True)
class ModelFiles:
    """The checkpoints a deployment loads (``--agent``, ``--policy``, ``--success-predictor``);
    None: the task's shipped agent and policy, and no success predictor."""

    agent: Path | None = None
    policy: Path | None = None
    success_predictor: Path | None = None


def load_deployment(task: Task, files: ModelFiles = ModelFiles()):
    """``(problem, policy, agent path as recorded)``: the frozen agent (``task``'s shipped one when
    None), the success predictor where given, and the Ask4Help policy (the shipped one when None)
    checked against both, resolved once into a :class:`HelpProblem`."""
    frozen, agent_path = load_agent_or_default(task, files.agent, policy=files.policy)
    predictor = load_predictor(task, files.success_predictor, frozen)
    net, setup, _ = load_policy_or_default(task, files.policy, frozen, predictor)
    return HelpProblem(task, setup, frozen, success_predictor=predictor), net, agent_path


def resolved_model_files(task: Task, files: ModelFiles = ModelFiles()) -> ModelFiles:
    """``files`` with every default resolved as :func:`load_deployment` resolves it: the policy (the
    task's shipped one when None) and the agent (the one the policy records, else the task's shipped
    one), as paths or ``module:attribute`` references a worker loads the same deployment from."""
    policy = files.policy if files.policy is not None else default_policy_path(task)
    if policy is None:
        raise Ask4HelpError(f"no shipped Ask4Help policy for task {task.name!r}; pass --policy PATH")
    agent = files.agent if files.agent is not None else recorded_agent(task, policy)
    if agent is None:
        agent = default_agent_path(task)
    if agent is None:
        raise Ask4HelpError(f"no shipped agent for task {task.name!r}; pass --agent PATH or --agent module:attribute")
    return ModelFiles(agent, policy, files.success_predictor)
