"""The RL² input x_t = [o_t, a_{t-1}, r_{t-1}, d_{t-1}], built for batches of observations.

Shared by :class:`~sb3_meta.common.wrappers.TrialWrapper` (one env, a batch of one) and
:class:`~sb3_meta.common.wrappers.VecTrialWrapper` (a whole ``VecEnv``), so that both build
exactly the same observations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space

PREV_ACTION_KEY = "prev_action"
PREV_REWARD_KEY = "prev_reward"
BOUNDARY_KEY = "episode_boundary"
IMAGE_KEY = "observation"
TRIAL_KEYS = (PREV_ACTION_KEY, PREV_REWARD_KEY, BOUNDARY_KEY)

SUPPORTED_ACTION_SPACES = (spaces.Discrete, spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)
FLAT_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)


def _one_hot(indices: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros((len(indices), size), dtype=np.float32)
    out[np.arange(len(indices)), indices] = 1.0
    return out


def encode_batch(space: spaces.Space, values: Any) -> np.ndarray:
    """Flatten a batch (leading axis) of elements of ``space`` to float32 rows; discrete parts become one-hot."""
    if isinstance(space, spaces.Discrete):
        return _one_hot(np.asarray(values, dtype=np.int64).reshape(-1) - int(space.start), int(space.n))
    if isinstance(space, spaces.MultiDiscrete):
        flat_values = np.asarray(values, dtype=np.int64).reshape(-1, space.nvec.size)
        starts = np.broadcast_to(np.asarray(space.start), space.nvec.shape).reshape(-1)
        sizes = space.nvec.reshape(-1)
        parts = [_one_hot(flat_values[:, j] - starts[j], int(sizes[j])) for j in range(sizes.size)]
        return np.concatenate(parts, axis=1)
    if isinstance(space, spaces.Box | spaces.MultiBinary):
        batch = np.asarray(values, dtype=np.float32)
        return batch.reshape(batch.shape[0], -1)
    raise TypeError(f"Cannot encode elements of {space}")


def _flat_bounds(space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(space, spaces.Box):
        return space.low.astype(np.float32).reshape(-1), space.high.astype(np.float32).reshape(-1)
    flat = spaces.flatten_space(space)
    assert isinstance(flat, spaces.Box)
    return np.zeros(flat.shape, np.float32), np.ones(flat.shape, np.float32)


class TrialInputs:
    """Builds trial observations for one inner observation space and action space.

    - A flat inner space (a ``Box`` that is not an image, ``Discrete``, ``MultiDiscrete``, ``MultiBinary``)
      gives a flat float32 ``Box``: the flattened observation (one-hot for discrete spaces), then the previous
      action (one-hot for ``Discrete``), the previous reward and the boundary flag.
    - An image (uint8 ``Box`` of rank 3, as SB3 defines it) or a ``Dict`` space gives a ``Dict``: the image
      under ``"observation"`` (or the inner dict's own entries), plus ``"prev_action"``, ``"prev_reward"`` and
      ``"episode_boundary"``. Images cannot carry the extra inputs, so the policy takes a dict
      (``MultiInputLstmPolicy``; RL2's ``CnnLstmPolicy`` is that policy).

    :param observation_space: observation space of the inner env
    :param action_space: action space of the inner env
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if not isinstance(action_space, SUPPORTED_ACTION_SPACES):
            raise TypeError(
                f"TrialWrapper supports Discrete, Box, MultiDiscrete and MultiBinary actions, got {action_space}"
            )
        self.inner_observation_space = observation_space
        self.action_space = action_space
        action_low, action_high = _flat_bounds(action_space)
        self.action_dim = action_low.size
        if isinstance(observation_space, spaces.Dict) or is_image_space(observation_space):
            self.is_dict = True
            inner = (
                dict(observation_space.spaces)
                if isinstance(observation_space, spaces.Dict)
                else {IMAGE_KEY: observation_space}
            )
            clashes = sorted(set(inner) & set(TRIAL_KEYS))
            if clashes:
                raise ValueError(
                    f"The observation dict already has the keys {clashes} that TrialWrapper adds; rename them"
                )
            extra = {
                PREV_ACTION_KEY: spaces.Box(action_low, action_high, dtype=np.float32),
                PREV_REWARD_KEY: spaces.Box(-np.inf, np.inf, (1,), dtype=np.float32),
                BOUNDARY_KEY: spaces.Box(0.0, 1.0, (1,), dtype=np.float32),
            }
            self.observation_space: spaces.Space = spaces.Dict({**inner, **extra})
        elif isinstance(observation_space, FLAT_OBSERVATION_SPACES):
            self.is_dict = False
            obs_low, obs_high = _flat_bounds(observation_space)
            low = np.concatenate([obs_low, action_low, [-np.inf, 0.0]]).astype(np.float32)
            high = np.concatenate([obs_high, action_high, [np.inf, 1.0]]).astype(np.float32)
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        else:
            raise TypeError(
                "TrialWrapper supports Box, Discrete, MultiDiscrete, MultiBinary and (non-nested) Dict "
                f"observations, got {observation_space}"
            )

    def encode_actions(self, actions: Any) -> np.ndarray:
        """A batch of actions as float32 rows ``[n, action_dim]`` (one-hot for discrete actions)."""
        return encode_batch(self.action_space, actions)

    def build(
        self, observations: Any, prev_actions: np.ndarray, prev_rewards: np.ndarray, boundaries: np.ndarray
    ) -> np.ndarray | dict[str, np.ndarray]:
        """x_t for a batch: inner observations plus encoded previous actions, rewards and boundary flags.

        :param observations: a batch of inner observations (array, or dict of arrays for ``Dict`` spaces)
        :param prev_actions: ``[n, action_dim]`` from :meth:`encode_actions` (zeros at a trial's start)
        :param prev_rewards: ``[n]`` previous rewards (zero at a trial's start)
        :param boundaries: ``[n]`` 1 where the previous step ended an inner episode (terminated or truncated)
        """
        rewards = np.asarray(prev_rewards, dtype=np.float32).reshape(-1, 1)
        flags = np.asarray(boundaries, dtype=np.float32).reshape(-1, 1)
        actions = np.asarray(prev_actions, dtype=np.float32)
        if not self.is_dict:
            flat = encode_batch(self.inner_observation_space, observations)
            return np.concatenate([flat, actions, rewards, flags], axis=1)
        inner = dict(observations) if isinstance(observations, dict) else {IMAGE_KEY: np.asarray(observations)}
        return {**inner, PREV_ACTION_KEY: actions, PREV_REWARD_KEY: rewards, BOUNDARY_KEY: flags}


def unbatch(observation: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | dict[str, np.ndarray]:
    """The single observation of a batch of one."""
    if isinstance(observation, dict):
        return {key: value[0] for key, value in observation.items()}
    return observation[0]


def batch_of_one(observation: Any) -> Any:
    """A single inner observation as a batch of one."""
    if isinstance(observation, dict):
        return {key: np.asarray(value)[None] for key, value in observation.items()}
    return np.asarray(observation)[None]
