"""Scene splits shared by the gridworld tasks, after RoboTHOR's: ``train`` scenes divided into
``train-agent`` (the frozen agent) and ``train-ask`` (Ask4Help), and unseen ``val`` and ``test``.
A scene id is ``<split>-<index>``, e.g. ``val-3``."""

from __future__ import annotations

from typing import Protocol

from ask4help.errors import UnknownChoiceError

SPLITS = ("train", "train-agent", "train-ask", "val", "test")
SPLIT_CODE = {"train": 0, "val": 1, "test": 2}  # mixed into each scene's generation seed


class SplitCounts(Protocol):
    n_train: int
    ask_fraction: float
    n_val: int
    n_test: int


def split_scene_ids(split: str, splits: SplitCounts) -> list[str]:
    """Scene ids of a split, e.g. ``["val-0", ..., "val-14"]`` for ``val``; the last
    ``ask_fraction`` of the train scenes are ``train-ask``."""
    n_agent = round(splits.n_train * (1 - splits.ask_fraction))
    if split == "train":
        return [f"train-{i}" for i in range(splits.n_train)]
    if split == "train-agent":
        return [f"train-{i}" for i in range(n_agent)]
    if split == "train-ask":
        return [f"train-{i}" for i in range(n_agent, splits.n_train)]
    if split == "val":
        return [f"val-{i}" for i in range(splits.n_val)]
    if split == "test":
        return [f"test-{i}" for i in range(splits.n_test)]
    raise UnknownChoiceError("split", split, SPLITS)


__all__ = ["SPLITS", "SPLIT_CODE", "SplitCounts", "split_scene_ids"]
