"""ObjectNav on MiniGrid: scenes, episodes, pose tables and the gymnasium environment."""

from ask4help.envs.objectnav.categories import CATEGORIES, NUM_CATEGORIES
from ask4help.envs.objectnav.env import NUM_ACTIONS, ObjectNavEnv
from ask4help.envs.objectnav.episodes import Episode, load_episodes
from ask4help.envs.objectnav.pose_tables import ACTION_NAMES

__all__ = ["ACTION_NAMES", "CATEGORIES", "NUM_ACTIONS", "NUM_CATEGORIES", "Episode", "ObjectNavEnv", "load_episodes"]
