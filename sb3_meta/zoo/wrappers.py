"""VecEnv wrappers the zoo launcher puts around the envs that rl-zoo3 builds, and a helper to rebuild one."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_meta.common.wrappers import SubEnvTasks, VecTrialWrapper


def trial_vec_env(venv: VecEnv, episodes_per_trial: int = 5) -> VecEnv:
    """RL² trial envs over the zoo's ``VecEnv`` of task envs: one episode of the result is one trial.

    rl-zoo3 applies it as a ``vec_env_wrapper`` (the launcher adds it to the RL² family's hyperparameters, so it
    is saved in ``config.yml`` and ``enjoy`` applies it too). The ``Monitor`` of each sub-env, inside, logs the
    inner episodes to the zoo's monitor files; the ``VecMonitor`` outside reports whole trials to SB3.

    :param venv: a ``VecEnv`` of envs of the task-distribution protocol
    :param episodes_per_trial: inner episodes per trial, the algorithm's ``episodes_per_trial``
    """
    return VecMonitor(VecTrialWrapper(venv, episodes_per_trial))


class TaskPerEpisode(VecEnvWrapper):
    """Every episode of every sub-env on its own task, drawn from that sub-env's task stream, and known.

    ``tasks[i]`` is the task of sub-env ``i``'s current episode. The task of the next episode is drawn and
    requested as soon as an episode starts, so that the ``VecEnv``'s auto-reset starts it; an episode never
    changes task, whatever the timing of the env's ``set_task`` (see
    :class:`~sb3_meta.common.wrappers.SubEnvTasks`). Used by the launcher's ``enjoy`` for the MAML family,
    which adapts to each episode's task before acting.

    :param venv: a ``VecEnv`` of envs of the task-distribution protocol
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.tasks: list[Any] = [None] * self.num_envs
        self._next_tasks: list[Any] = [None] * self.num_envs
        self.sub_env_tasks = SubEnvTasks(venv, type(self).__name__)

    def _draw(self, index: int) -> Any:
        return self.venv.env_method("sample_tasks", 1, indices=[index])[0][0]

    def reset(self) -> VecEnvObs:
        self.venv.reset()  # applies pending seeds, so that the tasks come from the seeded streams
        self.tasks = [self._draw(index) for index in range(self.num_envs)]
        for index, task in enumerate(self.tasks):
            self.sub_env_tasks.set_before_reset(index, task)
        observations = self.venv.reset()
        self._next_tasks = [self._draw(index) for index in range(self.num_envs)]
        for index, task in enumerate(self._next_tasks):
            self.sub_env_tasks.request(index, task)
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        for index in map(int, np.flatnonzero(dones)):
            self.tasks[index] = self._next_tasks[index]
            self.sub_env_tasks.restart(index, observations)
            self._next_tasks[index] = self._draw(index)
            self.sub_env_tasks.request(index, self._next_tasks[index])
        return observations, rewards, dones, infos


def env_factory_like(venv: VecEnv) -> Callable[[], gym.Env]:
    """A callable making one env as sub-env 0 of ``venv`` was made (same id and kwargs, without rendering)."""
    spec = venv.get_attr("spec", indices=[0])[0]
    if spec is None:
        raise ValueError("cannot rebuild the env: its sub-envs have no gymnasium spec (make them from a registered id)")
    kwargs = {key: value for key, value in spec.kwargs.items() if key != "render_mode"}
    env_id = spec.id
    return lambda: gym.make(env_id, **kwargs)
