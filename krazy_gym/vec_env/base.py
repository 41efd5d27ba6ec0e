"""The SB3 ``VecEnv`` plumbing that krazy_gym's batched envs share: task sources, seeding, auto-reset, episodes."""

from __future__ import annotations

import time
from collections.abc import Sequence
from itertools import repeat
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from krazy_gym.core.validation import check_actions

_NO_INFO: dict[str, Any] = {}


class TaskVecEnv(VecEnv):
    """SB3 ``VecEnv`` plumbing shared by the batched envs: task sources, seeding, auto-reset, episode records.

    At the end of an episode ``info`` carries ``terminal_observation``, ``TimeLimit.truncated`` and, as SB3's
    ``Monitor`` would, ``episode`` (``r``, ``l``, ``t``); ``env_is_wrapped(Monitor)`` is therefore true. With
    ``step_info=True`` every step's ``info`` also carries what the single env's does (slower; the default
    keeps per-step dicts empty, which is what training needs). ``set_task`` on a sub-env takes effect at its
    next reset (``defers_set_task``, which sb3_meta's trial wrappers read).

    ``step`` takes one integer action in 0..3 per sub-env (shape ``(num_envs,)``, or ``(num_envs, 1)``); floats,
    other shapes and actions out of range raise ``TypeError`` / ``ValueError``, and a step before the first
    ``reset()`` raises ``RuntimeError``, as the single envs do.
    """

    defers_set_task = True

    def __init__(self, envs: Sequence[gym.Env], seed: int | None = None, step_info: bool = False) -> None:
        self.envs = list(envs)
        self.step_info = step_info
        super().__init__(len(self.envs), self.envs[0].observation_space, self.envs[0].action_space)
        self.max_episode_steps = int(self.envs[0].max_episode_steps)  # type: ignore[attr-defined]
        self._episode_return = np.zeros(self.num_envs)
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._actions = np.zeros(self.num_envs, dtype=np.int64)
        self._start_time = time.time()
        self._started = False
        if seed is not None:
            self.seed(seed)

    # --- to implement per env --------------------------------------------------------------------------------
    def _load(self, indices: np.ndarray) -> None:
        """Start a new episode (of each sub-env's next task) in ``indices``."""
        raise NotImplementedError

    def _advance(self, actions: np.ndarray, infos: list[dict[str, Any]] | None) -> tuple[np.ndarray, np.ndarray]:
        """Step every sub-env; return ``(rewards, terminated)``; fill per-step ``infos`` if given."""
        raise NotImplementedError

    def _observe(self, indices: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    #: The ``info`` entry that :meth:`_final_values` fills at the end of an episode.
    final_info_key = "episode_stats"

    def _final_values(self, indices: np.ndarray, terminated: np.ndarray) -> list[Any]:
        """The :attr:`final_info_key` entry of each sub-env of ``indices``, whose episodes just ended."""
        raise NotImplementedError

    def _reset_info(self, index: int) -> dict[str, Any]:
        return {}

    def _render(self, index: int) -> np.ndarray:
        raise NotImplementedError

    def _touch(self, indices: np.ndarray) -> None:
        """Sub-envs ``indices`` were called or changed from outside: their next task must be asked for."""

    # --- VecEnv API ----------------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        for env, seed, options in zip(self.envs, self._seeds, self._options, strict=True):
            if seed is not None:
                env._np_random, env._np_random_seed = gym.utils.seeding.np_random(seed)
            if options and options.get("task") is not None:
                env.set_task(options["task"])  # type: ignore[attr-defined]
        self._reset_seeds()
        self._reset_options()
        every = np.arange(self.num_envs)
        self._touch(every)
        self._begin(every)
        self._started = True
        return self._observe()

    def _begin(self, indices: np.ndarray) -> None:
        self._load(indices)
        self._episode_return[indices] = 0.0
        self._steps[indices] = 0
        if self.step_info:
            for index in indices.tolist():
                self.reset_infos[index] = self._reset_info(index)

    def step_async(self, actions: np.ndarray) -> None:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        self._actions = check_actions(actions, self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        infos: list[dict[str, Any]] = list(map(dict.copy, repeat(_NO_INFO, self.num_envs)))  # fresh empty dicts
        rewards, terminated = self._advance(self._actions, infos if self.step_info else None)
        steps, episode_return = self._steps, self._episode_return
        steps += 1
        episode_return += rewards
        dones = terminated | (steps >= self.max_episode_steps)
        obs = self._observe()  # before the auto-reset: where an episode ended, its terminal observation
        finished = dones.nonzero()[0]
        if len(finished):
            elapsed = round(time.time() - self._start_time, 6)
            key = self.final_info_key
            ended = terminated.take(finished)
            # One comprehension builds every record; the terminal observations are views of one copied block.
            records = [
                {
                    "terminal_observation": terminal,
                    "TimeLimit.truncated": was_truncated,
                    "episode": {"r": total, "l": length, "t": elapsed},
                    key: value,
                }
                for terminal, was_truncated, total, length, value in zip(
                    obs.take(finished, axis=0),
                    np.logical_not(ended).tolist(),  # an episode that ended without terminating was truncated
                    episode_return.take(finished).tolist(),
                    steps.take(finished).tolist(),
                    self._final_values(finished, ended),
                    strict=True,
                )
            ]
            if self.step_info:
                for index, record in zip(finished.tolist(), records, strict=True):
                    infos[index].update(record)
            else:
                for index, record in zip(finished.tolist(), records, strict=True):
                    infos[index] = record
            self._begin(finished)
            obs[finished] = self._first_observations(finished)
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def _first_observations(self, indices: np.ndarray) -> np.ndarray:
        """The observations of the episodes that ``indices`` just began."""
        return self._observe(indices)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _targets(self, indices: VecEnvIndices) -> list[gym.Env]:
        return [self.envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._touch(np.asarray(self._get_indices(indices), dtype=np.int64))
        for env in self._targets(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        self._touch(np.asarray(self._get_indices(indices), dtype=np.int64))
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # The batched env records episodes itself, in Monitor's format.
        return [wrapper_class is Monitor for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self._render(index) for index in range(self.num_envs)]
