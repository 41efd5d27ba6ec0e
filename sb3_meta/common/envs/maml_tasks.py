"""Two tiny task distributions for MAML-family tests and examples, both following the task protocol.

- :class:`TwoArmedBanditEnv`: a bandit whose arm rewards are the task; small enough to enumerate every
  pre-update batch (the exact-gradient test of E-MAML).
- :class:`TwoArmedBanditVecEnv`: the same bandit natively batched as an SB3 ``VecEnv`` (numpy, no per-env
  Python), for tests that need thousands of meta-batches.
- :class:`PointNavigationEnv`: MAML's 2-D point navigation, a hidden goal per task, dense reward
  ``−‖position − goal‖``; ``Box`` actions, and an optional ``Dict`` observation for ``MultiInputPolicy``.

Importing this module registers ``sb3_meta/TwoArmedBandit-v0`` and ``sb3_meta/PointNavigation-v0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


@dataclass(frozen=True)
class BanditTask:
    """The deterministic reward of each arm."""

    arm_rewards: tuple[float, ...]


@dataclass(frozen=True)
class NavigationTask:
    """The hidden goal position."""

    goal: tuple[float, float]


class TwoArmedBanditEnv(gym.Env):
    """A bandit with ``horizon`` pulls per episode and a constant observation.

    :param tasks: the arm rewards of each task of the distribution (two arms by default, any number allowed)
    :param task_probs: the probability of each task (uniform by default)
    :param horizon: pulls per episode
    :param observation: the constant observation (a value other than 1 makes a linear policy's weight and
        bias move differently under a gradient step)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        tasks: Sequence[Sequence[float]] = ((1.0, 0.0), (0.0, 1.0)),
        task_probs: Sequence[float] | None = None,
        horizon: int = 1,
        observation: float = 1.0,
    ) -> None:
        if len({len(rewards) for rewards in tasks}) != 1:
            raise ValueError("Every task needs the same number of arms")
        self.tasks = [BanditTask(tuple(float(r) for r in rewards)) for rewards in tasks]
        probs = np.full(len(self.tasks), 1.0 / len(self.tasks)) if task_probs is None else np.asarray(task_probs)
        if probs.shape != (len(self.tasks),) or not np.isclose(probs.sum(), 1.0) or (probs < 0).any():
            raise ValueError("task_probs must be one non-negative probability per task, summing to 1")
        self.task_probs = probs / probs.sum()
        self.horizon = horizon
        self._observation = np.full(1, observation, dtype=np.float32)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Discrete(len(self.tasks[0].arm_rewards))
        self._fixed_task: BanditTask | None = None
        self._task = self.tasks[0]
        self._t = 0

    def sample_tasks(self, n: int) -> list[BanditTask]:
        picks = self.np_random.choice(len(self.tasks), size=n, p=self.task_probs)
        return [self.tasks[i] for i in picks]

    def set_task(self, task: BanditTask | None) -> None:
        self._fixed_task = task

    def get_task(self) -> BanditTask:
        return self._task

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options and "task" in options:
            self._fixed_task = options["task"]
        self._task = self._fixed_task if self._fixed_task is not None else self.sample_tasks(1)[0]
        self._t = 0
        return self._observation.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(self._task.arm_rewards[int(action)])
        self._t += 1
        return self._observation.copy(), reward, self._t >= self.horizon, False, {}


class TwoArmedBanditVecEnv(VecEnv):
    """``num_envs`` :class:`TwoArmedBanditEnv` sub-envs stepped together in numpy.

    Sub-envs follow the task protocol through ``env_method("sample_tasks" | "set_task" | "get_task", ...)``;
    tasks come from one stream, seeded by :meth:`seed` (applied at the next reset) like the sub-envs of a
    ``DummyVecEnv``. Keyword arguments are those of :class:`TwoArmedBanditEnv`.
    """

    def __init__(self, num_envs: int, **env_kwargs: Any) -> None:
        self.template = TwoArmedBanditEnv(**env_kwargs)
        super().__init__(num_envs, self.template.observation_space, self.template.action_space)
        self._rng = np.random.default_rng()
        self._fixed: list[BanditTask | None] = [None] * num_envs
        self._arm_rewards = np.zeros((num_envs, len(self.template.tasks[0].arm_rewards)))
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros(num_envs, dtype=np.int64)

    def sample_tasks(self, n: int) -> list[BanditTask]:
        picks = self._rng.choice(len(self.template.tasks), size=n, p=self.template.task_probs)
        return [self.template.tasks[i] for i in picks]

    def _start(self, indices: np.ndarray) -> None:
        for i in indices:
            task = self._fixed[i] if self._fixed[i] is not None else self.sample_tasks(1)[0]
            self._arm_rewards[i] = task.arm_rewards
        self._t[indices] = 0

    def _observations(self) -> np.ndarray:
        return np.repeat(self.template._observation[None], self.num_envs, axis=0)

    def reset(self) -> VecEnvObs:
        if self._seeds[0] is not None:
            self._rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._start(np.arange(self.num_envs))
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        rewards = self._arm_rewards[np.arange(self.num_envs), self._actions].astype(np.float32)
        self._t += 1
        dones = self._t >= self.template.horizon
        obs = self._observations()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {"terminal_observation": obs[i].copy(), "TimeLimit.truncated": False}
        self._start(np.flatnonzero(dones))
        return obs, rewards, dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name in ("sample_tasks", "set_task", "get_task") else None
        if value is None:
            value = getattr(self.template, attr_name)
        return [value] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"{type(self).__name__} does not support set_attr({attr_name!r})")

    def set_task(self, task: BanditTask | None, index: int = 0) -> None:
        self._fixed[index] = task

    def get_task(self, index: int = 0) -> BanditTask:
        return BanditTask(tuple(float(r) for r in self._arm_rewards[index]))

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        chosen = list(self._get_indices(indices))
        if method_name == "sample_tasks":
            return [self.sample_tasks(*method_args, **method_kwargs) for _ in chosen]
        if method_name in ("set_task", "get_task"):
            method = getattr(self, method_name)
            return [method(*method_args, index=i, **method_kwargs) for i in chosen]
        raise AttributeError(f"{type(self).__name__} has no env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


class PointNavigationEnv(gym.Env):
    """A point on the plane starts at the origin and moves by ``0.1 · clip(action, −1, 1)`` per step towards a
    hidden goal drawn uniformly from ``[−goal_range, goal_range]²``; reward ``−‖position − goal‖`` per step,
    ``horizon`` steps per episode (truncation). MAML's 2-D navigation benchmark, shortened.

    :param horizon: steps per episode
    :param goal_range: half-width of the square the goals are drawn from
    :param dict_observation: observe ``{"position": (2,), "time": (1,)}`` instead of the position alone
    """

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 20, goal_range: float = 0.5, dict_observation: bool = False) -> None:
        self.horizon = horizon
        self.goal_range = goal_range
        self.dict_observation = dict_observation
        position = spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
        if dict_observation:
            self.observation_space: spaces.Space = spaces.Dict(
                {"position": position, "time": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)}
            )
        else:
            self.observation_space = position
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._fixed_task: NavigationTask | None = None
        self._task = NavigationTask((0.0, 0.0))
        self._position = np.zeros(2)
        self._t = 0

    def sample_tasks(self, n: int) -> list[NavigationTask]:
        goals = self.np_random.uniform(-self.goal_range, self.goal_range, size=(n, 2))
        return [NavigationTask((float(x), float(y))) for x, y in goals]

    def set_task(self, task: NavigationTask | None) -> None:
        self._fixed_task = task

    def get_task(self) -> NavigationTask:
        return self._task

    def _observation(self) -> Any:
        position = self._position.astype(np.float32)
        if self.dict_observation:
            return {"position": position, "time": np.array([self._t / self.horizon], dtype=np.float32)}
        return position

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        if options and "task" in options:
            self._fixed_task = options["task"]
        self._task = self._fixed_task if self._fixed_task is not None else self.sample_tasks(1)[0]
        self._position = np.zeros(2)
        self._t = 0
        return self._observation(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self._position = self._position + 0.1 * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._t += 1
        reward = -float(np.linalg.norm(self._position - np.asarray(self._task.goal)))
        return self._observation(), reward, False, self._t >= self.horizon, {}


for _env_id, _entry_point in (
    ("sb3_meta/TwoArmedBandit-v0", f"{__name__}:TwoArmedBanditEnv"),
    ("sb3_meta/PointNavigation-v0", f"{__name__}:PointNavigationEnv"),
):
    if _env_id not in gym.registry:
        gym.register(_env_id, entry_point=_entry_point)
