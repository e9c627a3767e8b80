"""Record deployed episodes step by step: the help loop of an evaluation, with every step kept.

:func:`record_episodes` runs a helper on a list of episodes exactly as
:func:`ask4help.evaluation.evaluate.run_helper_who` does (the same loop, episodes, quotas, common
random numbers and the helper's reward configuration shown to the policy, so the recorded episodes
are the evaluated ones), and keeps, per step, the observation
the agent read, the action it proposed, the executed action and whose it was, and whether the helper
asked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ask4help.evaluation.evaluate import evaluation_loop
from ask4help.evaluation.helpers import Helper, HelperInputs
from ask4help.evaluation.lanes import LanePlan
from ask4help.help.noise import episode_identity
from ask4help.help.problem import HelpProblem
from ask4help.help.runner import run_episodes
from ask4help.improve.dataset import RecordedEpisode


class _Recorder:
    """A help loop (``HelpVectorEnv``) seen by :func:`run_episodes`, keeping each env's steps."""

    def __init__(self, loop):
        self.loop, self.num_envs = loop, loop.num_envs
        self.current: list[list[tuple]] = [[] for _ in range(self.num_envs)]
        self.finished: list[list[tuple[list[tuple], bool]]] = [[] for _ in range(self.num_envs)]

    @property
    def finished_who(self):
        return self.loop.finished_who

    def reset(self, seed=None):
        return self.loop.reset(seed=seed)

    def step(self, ask):
        loop = self.loop
        obs = {k: np.array(v, copy=True) for k, v in loop.task_obs.items()}
        proposed = loop.agent_action.copy()
        out = loop.step(ask)
        actions, expert = loop.last_actions, loop.last_expert_acts
        ask = np.asarray(ask).reshape(-1)
        for i in range(self.num_envs):
            step = ({k: v[i] for k, v in obs.items()}, int(proposed[i]), int(actions[i]), bool(expert[i]), int(ask[i]))
            self.current[i].append(step)
        done, infos = out[2], out[4]
        for i in np.flatnonzero(done).tolist():
            success = float(infos["episode_metrics"]["success"][i]) == 1.0
            self.finished[i].append((self.current[i], success))
            self.current[i] = []
        return out


def _episode(steps: list[tuple], success: bool, index: int, identity: str, round_: int, source: str, split: str):
    obs = {k: np.stack([s[0][k] for s in steps]) for k in steps[0][0]}
    expert = np.array([s[3] for s in steps], dtype=bool)
    action = np.array([s[2] for s in steps], dtype=np.int64)
    return RecordedEpisode(
        round=round_,
        source=source,
        split=split,
        episode_index=index,
        episode_id=identity,
        obs=obs,
        agent_action=np.array([s[1] for s in steps], dtype=np.int64),
        expert_action=np.where(expert, action, -1),
        action=action,
        expert_acted=expert,
        asked=np.array([s[4] for s in steps], dtype=bool),
        success=success,
    )


def record_episodes(
    problem: HelpProblem,
    helper: Helper,
    episodes: Sequence,
    split: str,
    plan: LanePlan = LanePlan(engine="auto"),
    round_: int = 0,
    source: str = "ask4help",
) -> list[RecordedEpisode]:
    """``helper`` on ``episodes`` of ``split`` with ``problem``'s agent and expert, every step recorded
    (in the order of ``episodes``), on ``plan.envs`` envs with seed ``plan.seed``; ``plan.engine``:
    ``auto``, ``batched`` or ``reference`` (the observations are the engine's: ``cached`` runs as
    ``auto``)."""
    seed = plan.seed
    num_envs = max(1, min(plan.envs, len(episodes)))
    identities = [episode_identity(e, k) for k, e in enumerate(episodes)]
    engine = "auto" if plan.engine == "cached" else plan.engine  # the observations are the engine's
    loop, _ = evaluation_loop(problem, helper, episodes, split, num_envs, engine)
    helper.reset(num_envs, seed)
    recorder = _Recorder(loop)
    quota = [len(episodes[i::num_envs]) for i in range(num_envs)]
    try:
        run_episodes(recorder, quota, lambda obs, start: helper.decide(HelperInputs.of(loop), obs, start), seed)
    finally:
        loop.close()
    out = []
    for k in range(len(episodes)):
        i, j = k % num_envs, k // num_envs
        steps, success = recorder.finished[i][j]
        out.append(_episode(steps, success, k, identities[k], round_, source, split))
    return out


__all__ = ["record_episodes"]
