"""Loading Ask4Help policy checkpoints, checked against the task and the frozen agent."""

from __future__ import annotations

from pathlib import Path

from ask4help.agents.base import FrozenAgent, weights_checksum
from ask4help.checkpoint import load_checkpoint
from ask4help.errors import CheckpointError
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.train import POLICY_KIND, TRAIN_SPLIT, HelpSetup, make_help_env, setup_from_meta


def load_help_policy(path: str | Path, task: str, agent: FrozenAgent, success_predictor=None):
    """``(policy, setup, meta)`` for an Ask4Help checkpoint made for ``task`` and ``agent``."""
    state, meta = load_checkpoint(path, expect_kind=POLICY_KIND, expect_task=task)
    expected = (meta.get("extra") or {}).get("agent_checksum")
    if expected and expected != weights_checksum(agent):
        raise CheckpointError(
            f"policy {path} was trained for another frozen agent (weights checksum {expected[:12]}..., "
            f"this agent {weights_checksum(agent)[:12]}...); pass the --agent it was trained with"
        )
    setup: HelpSetup = setup_from_meta(meta, f"policy {path}")
    uses_predictor = setup.policy.success_prob_repeat > 0
    if uses_predictor and success_predictor is None:
        raise CheckpointError(f"policy {path} reads a success predictor: pass --success-predictor")
    probe = make_help_env(setup, agent, TRAIN_SPLIT, 1, success_predictor=success_predictor if uses_predictor else None)
    policy = Ask4HelpPolicy(probe.single_observation_space, setup.policy)
    try:
        policy.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"policy {path} does not fit ({' '.join(str(e).split())[:200]})") from None
    policy.eval().requires_grad_(False)
    return policy, setup, meta
