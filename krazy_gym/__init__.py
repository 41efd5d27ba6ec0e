"""krazy_gym: the Krazy World and Krazy Maze task distributions as fast Gymnasium environments.

Importing the package registers every id of :data:`krazy_gym.registration.ENV_TABLE`.
"""

from krazy_gym.core.maze import MazeTask
from krazy_gym.core.task import KrazyTask
from krazy_gym.core.tiles import Tile
from krazy_gym.envs.krazy_maze import KrazyMazeEnv
from krazy_gym.envs.krazy_world import KrazyWorldEnv
from krazy_gym.registration import ENV_TABLE, register_envs, registered_ids
from krazy_gym.vec_env import make_vec_env

register_envs()

__all__ = [
    "ENV_TABLE",
    "KrazyMazeEnv",
    "KrazyTask",
    "KrazyWorldEnv",
    "MazeTask",
    "Tile",
    "make_vec_env",
    "registered_ids",
]
