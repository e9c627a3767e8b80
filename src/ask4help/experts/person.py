"""A person as the expert: the action is the key they pressed.

The help loop queries its expert only on the steps where the expert acts (``Expert.act``); with a
person, whoever drives the loop (``ask4help human serve``) waits for the key first and hands the
action over with :meth:`PersonExpert.answer`, so the loop and every metric stay exactly those of
the algorithmic expert's evaluation.
"""

from __future__ import annotations

import gymnasium as gym

from ask4help.experts.base import Expert


class PersonExpert(Expert):
    name = "person"

    def __init__(self):
        self._action: int | None = None

    def answer(self, action: int) -> None:
        """The person's action for the step about to be taken."""
        self._action = int(action)

    def act(self, env: gym.Env) -> int:
        if self._action is None:  # a driver bug, never a person's: the loop asked before the key came
            raise RuntimeError("the person has not answered this help request yet")
        action, self._action = self._action, None
        return action
