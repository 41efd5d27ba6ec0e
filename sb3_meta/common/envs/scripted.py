"""A deterministic task-distribution env whose episodes follow a script, for testing trial semantics."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ScriptedTaskEnv(gym.Env):
    """Episodes of fixed length with scripted rewards; the observation shows where the env is.

    Observation: ``[task, episode of the task, step in the episode]`` as float32, where "episode of the task"
    counts the resets since ``set_task`` was last called (0 for the first); ``set_task`` takes effect at the
    next reset. Reward at step ``t`` of
    episode ``k`` of the task: ``reward_table[k % len(reward_table)][t] + task_reward * task``. Episode ``k`` ends after
    ``episode_length`` steps, truncated when ``k`` is in ``truncated_episodes`` (modulo ``truncate_period``)
    and terminated otherwise. Actions (``Discrete(n_actions)``) change nothing. Tasks are integers drawn from
    the env's RNG.

    :param episode_length: steps per episode
    :param reward_table: rewards per (episode of the task, step); default all zeros
    :param truncated_episodes: which episodes of a task end by truncation instead of termination
    :param truncate_period: ``k % truncate_period`` is looked up in ``truncated_episodes``
    :param n_actions: size of the (ignored) discrete action space
    :param task_reward: reward added per step per unit of the task id (makes returns identify the task)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        episode_length: int = 3,
        reward_table: Sequence[Sequence[float]] | None = None,
        truncated_episodes: Sequence[int] = (1,),
        truncate_period: int = 2,
        n_actions: int = 3,
        task_reward: float = 0.0,
    ) -> None:
        self.episode_length = episode_length
        self.reward_table = np.zeros((1, episode_length)) if reward_table is None else np.asarray(reward_table, float)
        if self.reward_table.ndim != 2 or self.reward_table.shape[1] != episode_length:
            raise ValueError("reward_table must have one row of episode_length rewards per episode")
        self.truncated_episodes = set(truncated_episodes)
        self.truncate_period = truncate_period
        self.task_reward = task_reward
        self.observation_space = spaces.Box(-np.inf, np.inf, (3,), dtype=np.float32)
        self.action_space = spaces.Discrete(n_actions)
        self._task = 0
        self._next_task = 0
        self._new_task = True
        self._episode = 0
        self._step = 0

    def sample_tasks(self, n: int) -> list[int]:
        return [int(task) for task in self.np_random.integers(1, 1000, size=n)]

    def set_task(self, task: int) -> None:
        self._next_task = int(task)
        self._new_task = True

    def get_task(self) -> int:
        return self._next_task

    def _observation(self) -> np.ndarray:
        return np.array([self._task, self._episode, self._step], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options and "task" in options:
            self.set_task(options["task"])
        self._episode = 0 if self._new_task else self._episode + 1
        self._task = self._next_task
        self._new_task = False
        self._step = 0
        return self._observation(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(
            self.reward_table[self._episode % len(self.reward_table), self._step] + self.task_reward * self._task
        )
        self._step += 1
        done = self._step >= self.episode_length
        truncated = done and (self._episode % self.truncate_period) in self.truncated_episodes
        return self._observation(), reward, done and not truncated, truncated, {"scripted_step": self._step}
