"""A round's data from people: the trials of ``ask4help human serve`` as recorded episodes.

A trial's steps (who acted, the executed action, whether the policy asked) are in the study's SQLite
file; its observations are not, so each episode is played again from the DB alone, as
:mod:`ask4help.human.replay_trials` does (``env.reset`` with the trial's seed and its episode, then the
recorded actions in order: exact for tasks whose env is deterministic given the reset and the
actions). Where the person acted, the label is the person's action; the agent's proposal is not
recorded on those steps (``agent_action`` -1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ask4help.errors import Ask4HelpError
from ask4help.improve.dataset import RecordedEpisode

HELD_OUT = ("calib", "val", "test")


def _play(task, trial: dict, steps: list[dict]) -> dict[str, np.ndarray]:
    """The observations the agent read at each recorded step of ``trial``."""
    from ask4help.human.replay_trials import trial_episode

    env = task.env(trial["split"], 0)
    try:
        obs, _ = env.reset(
            seed=int(trial["seed"]), **task.episode_resetter(trial["split"])(trial_episode(task, trial))
        )
        seen = []
        for s in steps:
            seen.append(obs)
            obs, *_ = env.step(int(s["action"]))
    finally:
        env.close()
    return {k: np.stack([np.asarray(o[k]) for o in seen]) for k in seen[0]}


def check_trials(task, path: str | Path) -> tuple[list[dict], dict[int, list[dict]]]:
    """The complete trials of ``task`` in the study file ``path`` and their steps; refused in one line
    when the file has none, or when a trial is on a held-out split (calib, val or test: what the rounds
    are measured on)."""
    from ask4help.human.db import TrialDB

    path = Path(path)
    if not path.is_file():
        raise Ask4HelpError(f"--from-trials {path}: no such file")
    db = TrialDB(path, create=False)
    try:
        trials = [t for t in db.trials("complete") if t["task"] == task.name]
        steps = {t["id"]: db.steps(t["id"]) for t in trials}
    finally:
        db.close()
    if not trials:
        raise Ask4HelpError(f"--from-trials {path}: no complete trial of task {task.name!r}")
    held = sorted({t["split"] for t in trials} & set(HELD_OUT))
    if held:
        raise Ask4HelpError(
            f"--from-trials {path}: trials on {', '.join(held)}, where every round is measured; improve learns only "
            "from training splits (run the study with --split train-agent)"
        )
    return trials, steps


def trial_episodes(task, path: str | Path, agent_checksum: str, round_: int = 1) -> list[RecordedEpisode]:
    """The complete trials of ``task`` in the study file ``path`` as episodes of round ``round_``
    (:func:`check_trials`); refused in one line when one was played with another agent than
    ``agent_checksum``."""
    trials, steps = check_trials(task, path)
    other = sorted({t["agent_checksum"][:12] for t in trials if t["agent_checksum"] != agent_checksum})
    if other:
        raise Ask4HelpError(
            f"--from-trials {path}: trials played with another agent (weights {', '.join(other)}...) than round 0's "
            f"({agent_checksum[:12]}...)"
        )
    out = []
    for k, trial in enumerate(sorted(trials, key=lambda t: t["id"])):
        s = sorted(steps[trial["id"]], key=lambda x: x["t"])
        expert = np.array([x["who"] == "expert" for x in s], dtype=bool)
        action = np.array([int(x["action"]) for x in s], dtype=np.int64)
        out.append(
            RecordedEpisode(
                round=round_,
                source="human",
                split=trial["split"],
                episode_index=k,
                episode_id=f"{trial['participant']}/{trial['episode_id']}",
                obs=_play(task, trial, s),
                agent_action=np.where(expert, -1, action),
                expert_action=np.where(expert, action, -1),
                action=action,
                expert_acted=expert,
                asked=np.array([bool(x["asked"]) for x in s], dtype=bool),
                success=float(trial["success"] or 0.0) == 1.0,
            )
        )
    return out


__all__ = ["check_trials", "trial_episodes"]
