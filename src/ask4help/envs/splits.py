"""Scene splits shared by the gridworld tasks, after RoboTHOR's: ``train`` scenes divided into
``train-agent`` (the frozen agent) and ``train-ask`` (Ask4Help), and unseen ``val`` and ``test``.
A scene id is ``<split>-<index>``, e.g. ``val-3``.

One split RoboTHOR lacks: ``calib``, scenes drawn from the same generator as val and test that no
training ever sees and no result is reported on. ``ask4help calibrate`` measures its operating
points there by default, because a bound holds only for episodes like the calibration's: the
Ask4Help policy is trained on the train-ask scenes, so its success there flatters it (measured on
ObjectNav: the agent alone succeeds in 42.3% of train-ask and 42.7% of val episodes, but the
shipped policy at an ask threshold of 0.995 loses 6.5 points from train-ask to val).
"""

from __future__ import annotations

from typing import Protocol

from ask4help.errors import UnknownChoiceError

SPLITS = ("train", "train-agent", "train-ask", "calib", "val", "test")
SPLIT_CODE = {"train": 0, "val": 1, "test": 2, "calib": 3}  # mixed into each scene's generation seed


class SplitCounts(Protocol):
    n_train: int
    ask_fraction: float
    n_val: int
    n_test: int
    n_calib: int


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
    if split == "calib":
        return [f"calib-{i}" for i in range(splits.n_calib)]
    if split == "val":
        return [f"val-{i}" for i in range(splits.n_val)]
    if split == "test":
        return [f"test-{i}" for i in range(splits.n_test)]
    raise UnknownChoiceError("split", split, SPLITS)


def all_scene_ids(splits: SplitCounts) -> list[str]:
    """Every scene id the splits define (train, calib, val, test)."""
    return [s for split in ("train", "calib", "val", "test") for s in split_scene_ids(split, splits)]


def parse_scene_id(scene_id: str, splits: SplitCounts) -> tuple[str, int]:
    """``(split, index)`` of a scene id such as ``"val-3"``; a one-line error naming the valid ids
    otherwise."""
    from ask4help.errors import UnknownChoiceError

    split, _, idx = str(scene_id).rpartition("-")
    valid = all_scene_ids(splits)
    if split not in SPLIT_CODE or not idx.isdigit() or scene_id not in valid:
        raise UnknownChoiceError("scene id", scene_id, valid)
    return split, int(idx)


__all__ = ["SPLITS", "SPLIT_CODE", "SplitCounts", "all_scene_ids", "parse_scene_id", "split_scene_ids"]
