"""What ``python -m sb3_meta.zoo enjoy`` runs for a MAML-family model: adapt to each episode's task, then act.

A MAML or E-MAML model is an initialisation meant to be adapted; its pre-update policy is not what it was
trained to do well. So enjoy gives every episode a task of its own (drawn from the enjoy env's task stream, see
:class:`~sb3_meta.zoo.wrappers.TaskPerEpisode`), runs the inner update on that task first (``inner_steps``
steps, each from ``n_steps_per_task`` pre-update env steps in the model's own envs, not shown), and then plays the
episode with the adapted policy: the printed episode rewards are post-update returns.

RL² and E-RL² models need nothing of this: their enjoy env is made of trial envs (the ``vec_env_wrapper`` saved in
``config.yml``), and rl-zoo3's enjoy carries the LSTM state across each trial as it does for RecurrentPPO.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_meta.maml import MAML
from sb3_meta.zoo.wrappers import TaskPerEpisode, env_factory_like


def _row(observation: Any, index: int) -> Any:
    if isinstance(observation, dict):
        return {key: value[index : index + 1] for key, value in observation.items()}
    return observation[index : index + 1]


class AdaptingPolicy:
    """Stands for a MAML-family model in rl-zoo3's enjoy loop: ``predict`` acts with the policy adapted to the
    current episode's task of each sub-env of ``task_env``, adapting anew whenever an episode starts.

    :param model: the loaded MAML or E-MAML model, with an env to adapt in (``model.set_env``)
    :param task_env: the enjoy env, which knows each sub-env's current task
    """

    def __init__(self, model: MAML, task_env: TaskPerEpisode) -> None:
        self.model = model
        self.task_env = task_env
        self.policies: list[ActorCriticPolicy | None] = [None] * task_env.num_envs
        self.adapted_tasks: list[Any] = []

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, None]:
        n_envs = self.task_env.num_envs
        starts = np.ones(n_envs, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
        actions = []
        for index in range(n_envs):
            policy = self.policies[index]
            if policy is None or starts[index]:
                task = self.task_env.tasks[index]
                policy = self.policies[index] = self.model.adapt(task)
                self.adapted_tasks.append(task)
            action, _ = policy.predict(_row(observation, index), deterministic=deterministic)
            actions.append(action[0])
        return np.stack(actions), None


class AdaptingLoader:
    """Put in rl-zoo3's ``ALGOS`` table for enjoy: ``load`` returns an :class:`AdaptingPolicy`.

    :param algorithm: ``MAML`` or ``EMAML``
    :param task_env: returns the enjoy env (made by rl-zoo3 before it loads the model)
    """

    def __init__(self, algorithm: type[MAML], task_env: Callable[[], TaskPerEpisode]) -> None:
        self.algorithm = algorithm
        self.task_env = task_env

    def load(
        self, path: str, custom_objects: dict[str, Any] | None = None, device: str = "auto", **kwargs: Any
    ) -> AdaptingPolicy:
        # rl-zoo3's enjoy replaces clip_range by a schedule; in the MAML family it is a plain number, kept as saved.
        objects = {key: value for key, value in (custom_objects or {}).items() if key != "clip_range"}
        model = self.algorithm.load(path, device=device, custom_objects=objects, **kwargs)
        task_env = self.task_env()
        model.set_env(env_factory_like(task_env))
        return AdaptingPolicy(model, task_env)
