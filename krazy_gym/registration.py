"""The registered ids: one table, looped into ``gymnasium.register``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

#: id -> (entry point, constructor kwargs). Every id is also a valid ``krazy_gym.make_vec_env`` id.
ENV_TABLE: dict[str, tuple[str, dict[str, Any]]] = {
    # The paper's board: 10x10, local observations, permuted dynamics and palette.
    "KrazyWorld-v0": ("krazy_gym.envs.krazy_world:KrazyWorldEnv", {}),
    "KrazyWorld-Easy-v0": (
        "krazy_gym.envs.krazy_world:KrazyWorldEnv",
        dict(
            size=5,
            n_goals=3,
            death_fraction=0.10,
            ice_fraction=0.10,
            energy_fraction=0.0,
            n_teleporter_pairs=0,
            lock=False,
            energy_budget=20,
            dynamics="identity",
        ),
    ),
    "KrazyWorld-Global-v0": ("krazy_gym.envs.krazy_world:KrazyWorldEnv", dict(obs_mode="global")),
    "KrazyWorld-Image-v0": ("krazy_gym.envs.krazy_world:KrazyWorldEnv", dict(obs_mode="image")),
    "KrazyWorld-Chess-v0": ("krazy_gym.envs.krazy_world:KrazyWorldEnv", dict(dynamics="chess")),
    "KrazyMaze-v0": ("krazy_gym.envs.krazy_maze:KrazyMazeEnv", {}),
}


def register_envs() -> None:
    for env_id, (entry_point, kwargs) in ENV_TABLE.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=kwargs, disable_env_checker=False)


def registered_ids() -> list[str]:
    """The ids that ``import krazy_gym`` registers."""
    return list(ENV_TABLE)
