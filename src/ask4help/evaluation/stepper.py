"""One episode of the help loop, one step at a time, for whoever must act between two steps.

:func:`ask4help.evaluation.evaluate.run_helper` runs whole batches of episodes; a person at a web
page, or a replay that draws every step, needs the loop to stop after the help decision and before
the action: to show the red border and wait for a key, or to draw the frame the expert's step
starts from. :class:`EpisodeStepper` is that pause, built from the same pieces (``make_help_env``
with one env, the helper's ``decide`` on :class:`HelperInputs`, the loop's own ``step``), so an
episode stepped here gives exactly the metrics ``run_helper([episode], num_envs=1, seed=seed)``
gives (the tests check it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from gymnasium import spaces

from ask4help.evaluation.helpers import Helper, HelperInputs
from ask4help.experts.base import Expert
from ask4help.help.problem import HelpProblem
from ask4help.help.terms import BURDEN_METRICS, EXPERT, HELP_METRICS
from ask4help.help.train import make_help_env


@dataclass(frozen=True)
class StepRecord:
    t: int  # 0-based step index in the episode
    asked: bool  # the helper's decision was "expert"
    expert_acted: bool  # the expert took the step (asked, and the budget allowed it)
    action: int  # the action executed
    metrics: dict[str, float] | None  # the episode's metrics when this step ended it


class _Recorded(Expert):
    """The wrapped expert, remembering the action it gave (to record who did what)."""

    def __init__(self, expert: Expert):
        self.expert, self.name, self.last = expert, expert.name, None

    def seed(self, seed):
        self.expert.seed(seed)

    def act(self, env):
        self.last = int(self.expert.act(env))
        return self.last


class EpisodeStepper:
    """Episode ``episode`` of ``split`` of ``problem`` (its frozen agent and expert: None is the
    task's own) with a helper, seeded by ``seed``. After construction (and after each :meth:`step`)
    :attr:`asked` and :attr:`expert_acts` say who takes the next step; :meth:`step` takes it."""

    def __init__(
        self, problem: HelpProblem, helper: Helper, split: str, episode: Any, seed: int, reward_config: int = 0
    ):
        expert = problem.expert or problem.task.make_expert()
        self.expert = _Recorded(expert)
        problem = replace(problem.with_step_limit(helper.step_limit), expert=self.expert)
        self.loop = make_help_env(problem, split, 1, episodes=[episode], fixed_reward_config=reward_config)
        self.helper = helper
        self.keys = (*HELP_METRICS, *BURDEN_METRICS, *self.loop.metric_keys)
        expert.seed(seed)
        helper.reset(1, seed)
        self.obs, _ = self.loop.reset(seed=seed)
        self.t = 0
        self.done = False
        self.metrics: dict[str, float] | None = None
        self._decide(np.ones(1, dtype=bool))

    @property
    def env(self):
        """The task env, at the state the next step starts from."""
        return self.loop.envs[0]

    @property
    def task_obs(self):
        """The task env's observation of that state (a dict of arrays, or the array the env gives)."""
        one = {k: v[0] for k, v in self.loop.task_obs.items()}
        return one if isinstance(self.env.observation_space, spaces.Dict) else one.get("obs")

    def _decide(self, episode_start: np.ndarray) -> None:
        ask = self.helper.decide(HelperInputs.of(self.loop), self.obs, episode_start)
        self.ask = np.asarray(ask, dtype=np.int64).reshape(1)
        self.asked = bool(self.ask[0] == EXPERT)
        budget = self.loop.loop.budget
        self.expert_acts = self.asked and (budget is None or int(self.loop.expert_steps[0]) < budget)
        self.agent_action = int(self.loop.agent_action[0])

    def step(self) -> StepRecord:
        """Take the step (the expert is queried only when it acts) and decide the next one."""
        if self.done:
            raise RuntimeError("the episode is over")
        asked, expert_acts = self.asked, self.expert_acts
        self.expert.last = None
        self.obs, _, done, _, infos = self.loop.step(self.ask)
        action = self.expert.last if expert_acts else self.agent_action
        record = StepRecord(self.t, asked, expert_acts, int(action), None)
        self.t += 1
        if done[0]:
            block = infos["episode_metrics"]
            self.metrics = {k: float(block[k][0]) for k in self.keys}
            self.done = True
            self.loop.close()
            return replace(record, metrics=self.metrics)
        self._decide(done)
        return record


__all__ = ["EpisodeStepper", "StepRecord"]
