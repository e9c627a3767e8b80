"""Which key means which action, for a task env: the env's own ``human_keys`` (key in lower case ->
action) and ``action_names`` where it declares them (ObjectNav: W / ArrowUp MoveAhead, A /
ArrowLeft RotateLeft, D / ArrowRight RotateRight, E End); otherwise the digit keys 1..9 for
actions 0..8 (a task with more than 9 actions must declare its keys)."""

from __future__ import annotations

from ask4help.errors import Ask4HelpError


def action_keys(env) -> tuple[tuple[str, ...], dict[str, int]]:
    """``(action names, {key: action})`` for ``env`` (keys compared in lower case)."""
    task_env = getattr(env, "unwrapped", env)
    n = int(env.action_space.n)
    names = tuple(getattr(task_env, "action_names", None) or (f"action {i}" for i in range(n)))
    keys = getattr(task_env, "human_keys", None)
    if keys is None:
        if n > 9:
            raise Ask4HelpError(
                f"the task env has {n} actions: give its class a human_keys mapping "
                "(key -> action) for ask4help human serve"
            )
        keys = {str(i + 1): i for i in range(n)}
    keys = {str(k).lower(): int(a) for k, a in keys.items()}
    if len(names) != n or any(not 0 <= a < n for a in keys.values()):
        raise Ask4HelpError(f"the task env's action_names / human_keys do not fit its {n} actions")
    return names, keys


def key_help(names: tuple[str, ...], keys: dict[str, int]) -> list[dict]:
    """The instruction line of the page: per action, its name and keys."""
    label = {"arrowup": "↑", "arrowleft": "←", "arrowright": "→", "arrowdown": "↓"}
    out = []
    for a, name in enumerate(names):
        ks = [label.get(k, k.upper()) for k, v in keys.items() if v == a]
        out.append({"action": name, "keys": ks})
    return out
