"""A human study: the episodes, the frozen agent and the Ask4Help policy at its operating point,
and the keys a person presses (what ``ask4help human serve`` serves)."""

from __future__ import annotations

from ask4help.evaluation.deploy import DeploymentRule, load_ask4help
from ask4help.evaluation.episodes import study_episodes
from ask4help.help.loading import ModelFiles
from ask4help.tasks import Task


def build_study(
    task: Task, split: str, files: ModelFiles, rule: DeploymentRule, episodes: int, seed: int, step_delay: float
):
    """The study of ``episodes`` episodes of ``split`` (spread over its scenes, from ``seed``) with
    the checkpoints ``files`` deployed by ``rule``; the agent takes a step every ``step_delay`` s."""
    from ask4help.agents.base import weights_checksum
    from ask4help.human.keys import action_keys
    from ask4help.human.session import Study

    task_obj = task
    chosen, refs = study_episodes(task_obj, split, episodes, seed)
    env = task_obj.env(split, 0)
    names, keys = action_keys(env)
    env.close()
    loaded = load_ask4help(task_obj, files, rule)
    return Study(
        task=task_obj,
        split=split,
        episodes=chosen,
        episode_refs=refs,
        setup=loaded["setup"],
        agent=loaded["agent"],
        agent_path=loaded["agent_path"],
        agent_checksum=weights_checksum(loaded["agent"]),
        policy=loaded["policy"],
        policy_path=loaded["policy_path"],
        policy_checksum=weights_checksum(loaded["policy"]),
        reward_config=loaded["reward_config"],
        action_names=names,
        keys=keys,
        max_help=rule.max_help,
        deployment=loaded["deployment"],
        success_predictor=loaded["predictor"],
        seed=seed,
        step_delay=step_delay,
    )


__all__ = ["build_study"]
