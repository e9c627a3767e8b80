"""ObjectNav episodes: (scene, start pose, target category), generated deterministically.

Training samples episodes on the fly from a seeded RNG. The ``val`` and ``test`` lists are fixed
and versioned in the package (``ask4help/data/episodes/objectnav/<split>.json``): 15 scenes x 20
episodes = 300 each (RoboTHOR ships 1,800 val episodes; 300 evaluate in about a minute here).
``ask4help.envs.objectnav.episodes.write_fixed_lists`` regenerates them; a test checks that the
shipped files equal a fresh generation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ask4help.config import ObjectNavConfig
from ask4help.envs.episode_lists import EpisodeLists, scene_split_episodes
from ask4help.envs.grids import sample_pose_episode
from ask4help.envs.objectnav.categories import CATEGORIES
from ask4help.envs.objectnav.pose_tables import pose_tables
from ask4help.envs.objectnav.scenes import load_scene, split_scene_ids

FIXED_SPLITS = ("val", "test")


@dataclass(frozen=True)
class Episode:
    episode_id: str
    scene_id: str
    x: int
    y: int
    direction: int
    category: int
    shortest_path_length: int  # L*: optimal number of actions from the start pose, End included

    @property
    def category_name(self) -> str:
        return CATEGORIES[self.category]


def tables_for(scene_id: str, cfg: ObjectNavConfig):
    return pose_tables(scene_id, cfg.scene, cfg.splits, cfg.view_size)


def sample_episode(scene_id: str, rng: np.random.Generator, cfg: ObjectNavConfig, episode_id: str = "") -> Episode:
    """A random episode in ``scene_id``: a target category present in the scene and a free start
    pose at least ``min_start_distance`` actions away from every success pose."""
    scene = load_scene(scene_id, cfg.scene, cfg.splits)
    return sample_pose_episode(Episode, scene_id, tables_for(scene_id, cfg), scene.categories, rng, cfg, episode_id)


def generate_episodes(split: str, cfg: ObjectNavConfig = ObjectNavConfig()) -> list[Episode]:
    """The deterministic episode list of a split (``episodes_per_scene`` per scene)."""
    return scene_split_episodes(split, cfg, split_scene_ids, sample_episode)


LISTS = EpisodeLists("objectnav", FIXED_SPLITS, generate_episodes, Episode, ObjectNavConfig(), one_per_line=False)
# a split's versioned list as text, every fixed list rewritten, a split's episodes (see EpisodeLists)
episode_file, write_fixed_lists, load_episodes = LISTS.text, LISTS.write, LISTS.load
