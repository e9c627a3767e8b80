"""Choosing the evaluation episodes of a split (optionally filtered by scene and category)."""

from __future__ import annotations

from ask4help.config import ObjectNavConfig
from ask4help.envs.objectnav.categories import category_index
from ask4help.envs.objectnav.episodes import Episode, load_episodes
from ask4help.envs.objectnav.scenes import split_scene_ids
from ask4help.errors import Ask4HelpError, UnknownChoiceError


def select_episodes(
    split: str,
    cfg: ObjectNavConfig,
    scene: str | None = None,
    category: str | None = None,
    limit: int | None = None,
) -> list[Episode]:
    scenes = split_scene_ids(split, cfg.splits)  # validates the split
    if split.startswith("train"):
        # train splits have no fixed list: a deterministic generation, never used for training
        from ask4help.envs.objectnav.episodes import generate_episodes

        episodes = generate_episodes(split, cfg)
    else:
        episodes = load_episodes(split, cfg)
    if scene is not None:
        if scene not in scenes:
            raise UnknownChoiceError(f"{split} scene id", scene, scenes)
        episodes = [e for e in episodes if e.scene_id == scene]
    if category is not None:
        c = category_index(category)
        episodes = [e for e in episodes if e.category == c]
        if not episodes:
            raise Ask4HelpError(f"no {split} episode has target category {category!r}")
    if limit is not None:
        if limit < 1:
            raise Ask4HelpError(f"--episodes must be at least 1, got {limit}")
        episodes = episodes[:limit]
    return episodes
