"""Optional hooks an env may offer, found through its wrappers (gymnasium's ``get_wrapper_attr``).

Each is a context manager that changes how the env's steps make observations, never what a step
does to the state:

* ``observations_off()``: steps keep the last observation (for callers that read the state only,
  such as the oracle's expert takeovers);
* ``lookup_observations()``: observations are looked up instead of made, the same values (for
  callers that play many episodes of the same scenes: the oracle's traces, DAgger's rollouts).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import AbstractContextManager, ExitStack, contextmanager, nullcontext

HOOKS = ("observations_off", "lookup_observations")


def env_context(env, name: str) -> AbstractContextManager:
    """The env's context manager ``name`` where it (or a wrapper) has one, else a no-op."""
    if name not in HOOKS:
        raise ValueError(f"unknown env hook {name!r}; expected one of: {', '.join(HOOKS)}")
    try:
        make = env.get_wrapper_attr(name)
    except AttributeError:
        return nullcontext()
    return make() if callable(make) else nullcontext()


@contextmanager
def all_envs(envs: Iterable, name: str) -> Iterator[None]:
    """One context over every env's ``name`` (:func:`env_context`); those entered are left again
    however it ends."""
    with ExitStack() as stack:
        for env in envs:
            stack.enter_context(env_context(env, name))
        yield


__all__ = ["HOOKS", "all_envs", "env_context"]
