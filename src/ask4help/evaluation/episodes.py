"""Choosing the evaluation episodes of a split: a task's fixed list (optionally filtered, e.g. by
scene and category), or episodes drawn from the split by seed where the task has no fixed list."""

from __future__ import annotations

from ask4help.errors import Ask4HelpError
from ask4help.tasks import DRAWN_DEFAULT, Task


def select_episodes(
    task: Task,
    split: str,
    scene: str | None = None,
    category: str | None = None,
    limit: int | None = None,
    seed: int = 0,
) -> list:
    """The episodes to evaluate on ``split``: the task's fixed episodes (filtered, then the first
    ``limit``), or ``limit`` (default :data:`DRAWN_DEFAULT`) episodes drawn by ``seed``."""
    if limit is not None and limit < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {limit}")
    filters = {k: v for k, v in (("scene", scene), ("category", category)) if v is not None}
    if not task.has_fixed_episodes(split):
        if filters:
            raise Ask4HelpError(
                f"task {task.name!r} has no fixed {split} episodes to filter by "
                f"{' or '.join('--' + k for k in filters)}"
            )
        return task.episodes(split, limit or DRAWN_DEFAULT, seed)
    episodes = task.episodes(split)
    if filters:
        if task.filter_episodes is None:
            raise Ask4HelpError(
                f"task {task.name!r} cannot filter episodes by {' or '.join('--' + k for k in filters)}"
            )
        episodes = task.filter_episodes(episodes, split, **filters)
    return episodes[:limit] if limit is not None else episodes


def strided_episodes(task: Task, split: str, n: int, seed: int = 0) -> list:
    """``n`` episodes of ``split``: every ``len // n``-th of its fixed list (so every scene; the
    calibration's choice), or ``n`` drawn by ``seed``."""
    if n < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {n}")
    if task.has_fixed_episodes(split):
        pool = task.episodes(split)
        return pool[:: max(1, len(pool) // n)][:n]
    return task.episodes(split, n, seed)


def spread(episodes, n: int | None):
    """``n`` episodes spread evenly over the list (so over every scene), or all."""
    if n is None or n >= len(episodes):
        return list(episodes)
    if n < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {n}")
    step = len(episodes) / n
    return [episodes[int(k * step)] for k in range(n)]


def study_episodes(task: Task, split: str, n: int, seed: int) -> tuple[list, list[dict]]:
    """``n`` episodes of ``split`` (spread over the fixed list, so over its scenes; or drawn by
    seed) and how to find each again."""
    task.check_split(split)
    if task.has_fixed_episodes(split):
        full = task.episodes(split)
        idx = spread(list(range(len(full))), n)
        return [full[i] for i in idx], [{"list_index": i} for i in idx]
    seeds = task.episodes(split, n, seed)
    return seeds, [{"seed": s} for s in seeds]
