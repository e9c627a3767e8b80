"""``check_task(task)``: one episode run against the task contract, as gymnasium's ``check_env``.

It builds the task's ``val`` env and expert, starts the split's first episode (a fixed one, or a
seed drawn from the split), and lets the expert act until the episode ends or ``max_steps``. It
checks what the help loop relies on: a ``Dict`` or ``Box`` observation space whose observations
it contains, a ``Discrete`` action space, the expert's actions in it, ``info["success"]`` on the
last step (or ``info["episode_metrics"]``), and where the env has ``get_state()`` / ``set_state()``
(found through wrappers) that its state is JSON-able and that restoring it replays the next step
exactly. A broken contract raises :class:`TaskContractError` with one line saying what is wrong.
"""

from __future__ import annotations

import json

import numpy as np
from gymnasium import spaces

from ask4help.errors import Ask4HelpError
from ask4help.tasks.base import Task
from ask4help.tasks.contract import episode_metrics


class TaskContractError(Ask4HelpError):
    """A task breaks the contract ``check_task`` checks."""


def _method(env, name: str):
    try:
        fn = env.get_wrapper_attr(name)
    except AttributeError:
        return None
    return fn if callable(fn) else None


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b))


def _check_spaces(task: Task, env) -> None:
    if not isinstance(env.action_space, spaces.Discrete):
        raise TaskContractError(
            f"task {task.name!r}: the env's action space is {env.action_space}, the help "
            "loop needs a gymnasium.spaces.Discrete"
        )
    if not isinstance(env.observation_space, (spaces.Dict, spaces.Box)):
        raise TaskContractError(
            f"task {task.name!r}: the env's observation space is {env.observation_space}, "
            "expected a gymnasium.spaces.Dict or Box"
        )


def _check_obs(task: Task, env, obs, when: str) -> None:
    if not env.observation_space.contains(obs):
        raise TaskContractError(
            f"task {task.name!r}: the observation after {when} is not in the env's "
            f"observation space {env.observation_space}"
        )


def _check_state_round_trip(task: Task, env, expert) -> None:
    get_state, set_state = _method(env, "get_state"), _method(env, "set_state")
    if get_state is None or set_state is None:
        return  # optional: without them a resumed run is not exact (and says so)
    state = get_state()
    try:
        text = json.dumps(state)
    except (TypeError, ValueError) as e:
        raise TaskContractError(f"task {task.name!r}: env.get_state() is not JSON-able ({e})") from None
    action = int(expert.act(env))
    first = env.step(action)
    set_state(json.loads(text))
    again = env.step(action)
    if not (_same(first[0], again[0]) and first[1] == again[1] and first[2:4] == again[2:4]):
        raise TaskContractError(
            f"task {task.name!r}: after env.set_state(env.get_state()) the same action gave "
            "another step (observation, reward or done flags differ)"
        )
    set_state(json.loads(text))


def check_task(task: Task, split: str = "val", max_steps: int = 10_000) -> dict[str, float]:
    """Run one expert episode of ``task`` on ``split`` against the contract; returns its metrics.

    Raises :class:`TaskContractError` (one line) on the first thing that is wrong."""
    if not isinstance(task, Task):
        raise TaskContractError(f"check_task needs an ask4help.Task, got {type(task).__name__}")
    env = task.env(split, 0)
    try:
        _check_spaces(task, env)
        expert = task.make_expert()
        episode = task.episodes(split, 1, seed=0)[0]
        obs, info = env.reset(**task.episode_resetter(split)(episode))
        _check_obs(task, env, obs, "reset")
        for step in range(1, max_steps + 1):
            action = expert.act(env)
            if not env.action_space.contains(int(action)):
                raise TaskContractError(
                    f"task {task.name!r}: the expert's action {action!r} is not in the env's "
                    f"action space {env.action_space}"
                )
            obs, _, terminated, truncated, info = env.step(int(action))
            _check_obs(task, env, obs, f"step {step}")
            if step == 1 and not (terminated or truncated):
                _check_state_round_trip(task, env, expert)  # mid-episode, where a state has something to say
            if terminated or truncated:
                try:
                    return episode_metrics(info, step, task.metric_keys)
                except Ask4HelpError as e:
                    raise TaskContractError(f"task {task.name!r}: {e}") from None
        raise TaskContractError(
            f"task {task.name!r}: the expert's episode did not end within {max_steps} steps "
            "(the env must terminate or truncate)"
        )
    finally:
        env.close()


__all__ = ["TaskContractError", "check_task"]
