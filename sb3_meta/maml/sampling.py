"""Sampling a batch per task from one vectorised env, each task with its own policy parameters.

Sub-env ``j`` of the ``VecEnv`` runs task ``j // envs_per_task``. Every batch starts from a fresh reset on
its tasks; sub-envs auto-reset inside the batch as SB3 ``VecEnv``s do.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.functional import (
    ActionDistribution,
    Observation,
    Parameters,
    PolicyOutputs,
    UniqueRows,
    shared_outputs,
    task_batched_outputs,
    unique_rows,
)
from sb3_meta.maml import native_mlp

StepHook = Callable[[dict[str, Any]], bool]


@dataclass
class Rollout:
    """What one batch of ``n_tasks × n_steps`` env steps gave.

    ``observations`` / ``actions`` / ``log_probs`` are laid out ``[n_tasks, n_steps, ...]`` (a task's sub-envs
    one after the other); the per-step arrays ``rewards`` / ``dones`` / ``time_steps`` / ``values`` are
    ``[n_envs, steps_per_env]`` (one row per sub-env, task-major) for the backward recursions.
    """

    observations: Observation
    actions: th.Tensor
    log_probs: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    time_steps: th.Tensor
    values: th.Tensor | None
    last_values: th.Tensor | None
    episode_returns: list[list[float]] = field(default_factory=list)
    episode_stats: list[list[dict[str, Any]]] = field(default_factory=list)
    #: per task, 1.0 / 0.0 for each completed episode in which some step had ``info["success"]`` true / false
    #: (empty lists when the env reports no ``"success"``)
    episode_successes: list[list[float]] = field(default_factory=list)
    #: the linear baseline's per-task weights fitted on this rollout, once computed
    baseline_weights: th.Tensor | None = None
    #: :meth:`unique_observations`, once computed (``False``: not yet)
    _unique: UniqueRows | None | bool = field(default=False, repr=False)

    @property
    def n_tasks(self) -> int:
        return self.log_probs.shape[0]

    def unique_observations(self) -> UniqueRows | None:
        """``observations`` without each task's duplicate rows (:func:`~sb3_meta.common.functional.unique_rows`),
        computed once; ``None`` where that does not pay."""
        if self._unique is False:
            self._unique = unique_rows(self.observations)
        return cast(UniqueRows | None, self._unique)

    def rows_to_tasks(self, per_step: th.Tensor) -> th.Tensor:
        """``[n_envs, steps_per_env]`` → ``[n_tasks, n_steps]``."""
        return per_step.reshape(self.n_tasks, -1)

    def reward_per_step(self) -> th.Tensor:
        """``[n_tasks]``: the task's total (undiscounted) reward divided by its number of steps."""
        return self.rows_to_tasks(self.rewards).mean(dim=1)

    def mean_episode_returns(self) -> np.ndarray:
        """``[n_tasks]``: mean return of the task's completed episodes (its running total if none completed)."""
        return np.array([np.mean(returns) for returns in self.episode_returns], dtype=np.float64)

    def success_rates(self) -> np.ndarray | None:
        """``[n_tasks]``: fraction of the task's episodes that succeeded (see ``episode_successes``; NaN for a
        task without any), or ``None`` when the env reports no ``info["success"]``."""
        if not any(self.episode_successes):
            return None
        return np.array([np.mean(s) if s else np.nan for s in self.episode_successes], dtype=np.float64)


def set_tasks(venv: VecEnv, tasks: Sequence[Any], envs_per_task: int) -> None:
    """Give sub-envs ``i*envs_per_task ... (i+1)*envs_per_task - 1`` task ``i``; the next reset uses it."""
    for i, task in enumerate(tasks):
        venv.env_method("set_task", task, indices=list(range(i * envs_per_task, (i + 1) * envs_per_task)))


def _to_tensor(obs: Any, device: th.device) -> Observation:
    if isinstance(obs, dict):
        return {key: th.as_tensor(value, device=device) for key, value in obs.items()}
    return th.as_tensor(obs, device=device)


def _group(obs: Observation, n_tasks: int) -> Observation:
    """``[n_envs, ...]`` → ``[n_tasks, envs_per_task, ...]``."""
    if isinstance(obs, dict):
        return {key: value.reshape(n_tasks, -1, *value.shape[1:]) for key, value in obs.items()}
    return obs.reshape(n_tasks, -1, *obs.shape[1:])


def _stack_steps(steps: list[Any], n_tasks: int) -> Any:
    """A list over time of ``[n_envs, ...]`` → ``[n_tasks, envs_per_task * n_time, ...]``, task-major."""
    if isinstance(steps[0], dict):
        return {key: _stack_steps([step[key] for step in steps], n_tasks) for key in steps[0]}
    stacked = th.stack(steps, dim=1)  # [n_envs, time, ...]
    return stacked.reshape(n_tasks, -1, *stacked.shape[2:])


class TaskSampler:
    """Collects :class:`Rollout` batches with per-task parameters.

    :param outputs: the policy-output module (with values when a critic is needed)
    :param distribution: the action distribution of the policy
    :param envs_per_task: sub-envs per task
    :param steps_per_env: env steps of each sub-env per batch
    :param bootstrap_gamma: with a critic, the value of the observation at a time-limit truncation is added to
        the reward as ``γ V(s_T)``, as SB3's PPO does; ``None``: no bootstrapping
    """

    def __init__(
        self,
        outputs: PolicyOutputs,
        distribution: ActionDistribution,
        envs_per_task: int,
        steps_per_env: int,
        bootstrap_gamma: float | None,
    ) -> None:
        self.outputs = outputs
        self.distribution = distribution
        self.envs_per_task = envs_per_task
        self.steps_per_env = steps_per_env
        self.bootstrap_gamma = bootstrap_gamma
        self.device = next(outputs.parameters()).device
        self._plan: native_mlp.PolicyPlan | None = None  # the compiled step's, while a batch is sampled

    def _forward(self, obs: Observation, n_tasks: int, adapted: Parameters | None, shared: Parameters) -> Any:
        if self._plan is not None:  # the compiled step, on this batch's parameters
            return self._plan.outputs(cast(th.Tensor, obs))
        if adapted is None:  # every task still at θ: one ordinary forward pass
            return shared_outputs(self.outputs, obs)
        outputs = task_batched_outputs(self.outputs, adapted, shared, _group(obs, n_tasks))
        return {key: value.reshape(-1, *value.shape[2:]) for key, value in outputs.items()}

    @th.no_grad()
    def collect(
        self,
        venv: VecEnv,
        tasks: Sequence[Any],
        adapted: Parameters | None,
        shared: Parameters,
        generator: th.Generator | None,
        deterministic: bool = False,
        on_step: StepHook | None = None,
    ) -> Rollout | None:
        """One batch on ``tasks`` (``venv`` must have ``len(tasks) * envs_per_task`` sub-envs).

        :param adapted: per-task parameters ``[n_tasks, ...]``, or ``None`` for the current policy for all
        :param on_step: called after every vectorised step with the loop's locals; returning ``False`` stops
            sampling and makes this return ``None``
        """
        n_tasks, n_envs = len(tasks), venv.num_envs
        if n_envs != n_tasks * self.envs_per_task:
            raise ValueError(f"{n_tasks} tasks need {n_tasks * self.envs_per_task} sub-envs, the env has {n_envs}")
        self._plan = native_mlp.plan(self.outputs, adapted, shared, n_tasks)
        try:
            return self._collect(venv, tasks, n_tasks, adapted, shared, generator, deterministic, on_step)
        finally:
            self._plan = None

    def _collect(
        self,
        venv: VecEnv,
        tasks: Sequence[Any],
        n_tasks: int,
        adapted: Parameters | None,
        shared: Parameters,
        generator: th.Generator | None,
        deterministic: bool,
        on_step: StepHook | None,
    ) -> Rollout | None:
        n_envs = venv.num_envs
        set_tasks(venv, tasks, self.envs_per_task)
        obs = venv.reset()
        box = self.distribution.action_space if isinstance(self.distribution.action_space, spaces.Box) else None
        n_steps = self.steps_per_env
        # Per-step arrays live in numpy until the batch ends (one tensor conversion per batch, not per step).
        reward_rows = np.zeros((n_envs, n_steps), dtype=np.float32)
        done_rows = np.zeros((n_envs, n_steps), dtype=bool)
        time_rows = np.zeros((n_envs, n_steps), dtype=np.int64)
        observations, actions_per_step, log_probs, values = [], [], [], []
        episode_time = np.zeros(n_envs, dtype=np.int64)
        running_return = np.zeros(n_envs, dtype=np.float64)
        episode_returns: list[list[float]] = [[] for _ in range(n_tasks)]
        episode_stats: list[list[dict[str, Any]]] = [[] for _ in range(n_tasks)]
        episode_successes: list[list[float]] = [[] for _ in range(n_tasks)]
        succeeded = np.full(n_envs, np.nan)  # NaN: no step of the running episode reported "success"
        obs_tensor = _to_tensor(obs, self.device)
        for step in range(n_steps):
            outputs = self._forward(obs_tensor, n_tasks, adapted, shared)
            actions, log_prob = self.distribution.sample_with_log_prob(outputs, generator, deterministic)
            env_actions = actions.cpu().numpy()
            if box is not None:
                env_actions = np.clip(env_actions, box.low, box.high)
            # The names `new_obs`, `rewards`, `dones`, `infos` are what SB3 callbacks read from the locals.
            new_obs, rewards, dones, infos = venv.step(env_actions)
            reward_rows[:, step] = rewards
            if self.bootstrap_gamma is not None:
                reward_rows[:, step] += self._bootstrap(infos, n_tasks, adapted, shared, self.bootstrap_gamma)
            done_rows[:, step] = dones
            time_rows[:, step] = episode_time
            observations.append(obs_tensor)
            actions_per_step.append(actions)
            log_probs.append(log_prob)
            if "value" in outputs:
                values.append(outputs["value"])
            running_return += rewards
            episode_time += 1
            if "success" in infos[0]:  # envs that report success do so at every step (Meta-World)
                flags = np.array([float(bool(info.get("success", False))) for info in infos])
                succeeded = np.fmax(succeeded, flags)
            ended = np.flatnonzero(dones)
            if len(ended):  # per finished episode: Python lists of plain floats, one array read each
                for j, task, episode_return, success in zip(
                    ended.tolist(),
                    (ended // self.envs_per_task).tolist(),
                    running_return[ended].tolist(),
                    succeeded[ended].tolist(),
                    strict=True,
                ):
                    episode_returns[task].append(episode_return)
                    if "episode_stats" in infos[j]:
                        episode_stats[task].append(infos[j]["episode_stats"])
                    if not math.isnan(success):
                        episode_successes[task].append(success)
                running_return[ended], episode_time[ended], succeeded[ended] = 0.0, 0, np.nan
            if on_step is not None and not on_step(locals()):
                return None
            obs_tensor = _to_tensor(new_obs, self.device)
        for i in range(n_tasks):
            if not episode_returns[i]:  # no episode of the task ended inside the batch: count the cut one
                rows = slice(i * self.envs_per_task, (i + 1) * self.envs_per_task)
                episode_returns[i].append(float(running_return[rows].mean()))
                if not np.isnan(succeeded[rows]).all():
                    episode_successes[i].append(float(np.nanmean(succeeded[rows])))
        last_values = self._forward(obs_tensor, n_tasks, adapted, shared)["value"] if values else None
        return Rollout(
            observations=_stack_steps(observations, n_tasks),
            actions=_stack_steps(actions_per_step, n_tasks),
            log_probs=_stack_steps(log_probs, n_tasks),
            rewards=th.as_tensor(reward_rows, device=self.device),
            dones=th.as_tensor(done_rows, device=self.device),
            time_steps=th.as_tensor(time_rows, device=self.device),
            values=th.stack(values, dim=1) if values else None,
            last_values=last_values,
            episode_returns=episode_returns,
            episode_stats=episode_stats,
            episode_successes=episode_successes,
        )

    def _bootstrap(
        self,
        infos: list[dict[str, Any]],
        n_tasks: int,
        adapted: Parameters | None,
        shared: Parameters,
        gamma: float,
    ) -> np.ndarray | float:
        """``γ V(s_T)`` for the sub-envs truncated by a time limit at this step, 0 for the others."""
        truncated = [j for j, info in enumerate(infos) if info.get("TimeLimit.truncated", False)]
        if not truncated or "terminal_observation" not in infos[truncated[0]]:
            return 0.0
        # One forward over every sub-env's terminal observation slot, so each task keeps its own parameters.
        first = infos[truncated[0]]["terminal_observation"]
        if isinstance(first, dict):
            batch: Any = {key: np.stack([first[key]] * len(infos)) for key in first}
            for j in truncated:
                for key in first:
                    batch[key][j] = infos[j]["terminal_observation"][key]
        else:
            batch = np.stack([first] * len(infos))
            for j in truncated:
                batch[j] = infos[j]["terminal_observation"]
        terminal_values = self._forward(_to_tensor(batch, self.device), n_tasks, adapted, shared)["value"]
        bonus = np.zeros(len(infos), dtype=np.float32)
        bonus[truncated] = gamma * terminal_values[truncated].cpu().numpy()
        return bonus
