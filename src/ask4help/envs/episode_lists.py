"""Versioned episode lists of the fixed splits (val, test), the same for every built-in task.

A task's fixed lists live in the package as ``data/episodes/<task>/<split>.json``: the split, the
hash of the task config that generated them and the episodes. :meth:`EpisodeLists.load` reads a
list back (validated) when its config hash is the one asked for, and otherwise generates the
episodes (a non-default config gets its own deterministic list); :meth:`EpisodeLists.write`
regenerates the files and :meth:`EpisodeLists.text` is what it writes, so a test can check that a
committed list is not stale.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from typing_extensions import TypedDict

from ask4help.config import config_hash


@dataclass(frozen=True)
class EpisodeLists:
    """The fixed lists of one task: its data folder name, its fixed splits, how a split's episodes
    are generated from a config, and the task's episode dataclass (a list file's episodes are
    checked against it when it is read)."""

    folder: str
    splits: Sequence[str]
    generate: Callable[[str, Any], list]
    episode_type: type
    default: Any  # the task's default config (the one its committed lists were made with)
    one_per_line: bool = True  # one episode per line; else json's indent=0 (ObjectNav's files)

    @property
    def schema(self) -> Any:
        """The pydantic schema (a TypedDict) of a list file."""
        return TypedDict("EpisodeFile", {"split": str, "config_hash": str, "episodes": list[self.episode_type]})

    def path(self, split: str) -> Path:
        return Path(str(resources.files("ask4help") / "data" / "episodes" / self.folder / f"{split}.json"))

    def text(self, split: str, cfg=None) -> str:
        """The text of a split's list under ``cfg`` (None: the default; what :meth:`write` writes)."""
        cfg = self.default if cfg is None else cfg
        data = {
            "split": split,
            "config_hash": config_hash(cfg),
            "episodes": [asdict(e) for e in self.generate(split, cfg)],
        }
        if not self.one_per_line:
            return json.dumps(data, indent=0) + "\n"
        return json.dumps(data, separators=(",", ":")).replace('{"episode_id"', '\n{"episode_id"') + "\n"

    def write(self, cfg=None, root: Path | None = None) -> list[Path]:
        """Regenerate every fixed split's file (into ``root``, else the package's folder)."""
        cfg = self.default if cfg is None else cfg
        paths = []
        for split in self.splits:
            path = (root / f"{split}.json") if root else self.path(split)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(self.text(split, cfg))
            paths.append(path)
        return paths

    def load(self, split: str, cfg=None) -> list:
        """A split's episodes: the versioned list for a fixed split under the config it was made
        with, otherwise a deterministic generation (also a fixed split under another config)."""
        cfg = self.default if cfg is None else cfg
        if split in self.splits:
            path = self.path(split)
            if path.exists():
                from ask4help.validation import parse, read_json_file

                where = f"episode list {self.folder}/{path.name}"
                data = parse(self.schema, read_json_file(path, where), where)
                if data["config_hash"] == config_hash(cfg):
                    return list(data["episodes"])
        return self.generate(split, cfg)


def per_scene(scene_ids: Sequence[str], splits_cfg, sample: Callable[[str, Any, int], Any]) -> list:
    """``splits_cfg.episodes_per_scene`` episodes of each scene, ``sample(scene_id, rng, k)`` with
    one generator per scene seeded by ``splits_cfg.episode_seed`` and the scene id (so a scene's
    episodes do not depend on the others)."""
    episodes = []
    for scene_id in scene_ids:
        rng = np.random.default_rng([splits_cfg.episode_seed, *scene_id.encode()])
        episodes.extend(sample(scene_id, rng, k) for k in range(splits_cfg.episodes_per_scene))
    return episodes


def scene_split_episodes(split: str, cfg, scene_ids: Callable[[str, Any], Sequence[str]], sample: Callable) -> list:
    """The deterministic episode list of ``split`` (``episodes_per_scene`` per scene, :func:`per_scene`)
    over the scenes ``scene_ids(split, cfg.splits)``: episode ``k`` of a scene is
    ``sample(scene_id, rng, cfg, episode_id=f"{scene_id}/{k}")``."""
    return per_scene(
        scene_ids(split, cfg.splits), cfg.splits, lambda s, rng, k: sample(s, rng, cfg, episode_id=f"{s}/{k}")
    )


__all__ = ["EpisodeLists", "per_scene", "scene_split_episodes"]
