"""Choosing the evaluation episodes of a split: a task's fixed list (optionally filtered, e.g. by
scene and category), or episodes drawn from the split by seed where the task has no fixed list."""

from __future__ import annotations

from ask4help.errors import Ask4HelpError
from ask4help.tasks import DRAWN_DEFAULT, Task, get_task


def select_episodes(
    task: Task | str,
    split: str,
    scene: str | None = None,
    category: str | None = None,
    limit: int | None = None,
    seed: int = 0,
) -> list:
    """The episodes to evaluate on ``split``: the task's fixed episodes (filtered, then the first
    ``limit``), or ``limit`` (default :data:`DRAWN_DEFAULT`) episodes drawn by ``seed``."""
    task = get_task(task)
    if limit is not None and limit < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {limit}")
    filters = {k: v for k, v in (("scene", scene), ("category", category)) if v is not None}
    if not task.has_fixed_episodes(split):
        if filters:
            raise Ask4HelpError(f"task {task.name!r} has no fixed {split} episodes to filter by "
                                f"{' or '.join('--' + k for k in filters)}")
        return task.episodes(split, limit or DRAWN_DEFAULT, seed)
    episodes = task.episodes(split)
    if filters:
        if task.filter_episodes is None:
            raise Ask4HelpError(f"task {task.name!r} cannot filter episodes by {' or '.join('--' + k for k in filters)}")
        episodes = task.filter_episodes(episodes, split, **filters)
    return episodes[:limit] if limit is not None else episodes
