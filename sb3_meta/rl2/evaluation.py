"""The paper's RL² test protocol (Appendix C): whole trials on fixed held-out tasks, hidden state carried."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.evaluation import MetaEvalReport, heuristics_from_episode_stats
from sb3_meta.common.wrappers.vec_trial import next_task_setter
from sb3_meta.rl2 import native_lstm
from sb3_meta.rl2.collection import fused_collection_applies

MAX_TRIAL_STEPS = 1_000_000
#: seed of the trial envs' own randomness in an evaluation (the same at every evaluation, so that two models
#: are compared on the same draws); independent of the held-out tasks' ``eval_task_seed``
EVAL_TRIAL_SEED = 1_000_001


class _Actor:
    """The actions a recurrent model takes, step after step, in the sub-envs of one ``VecEnv``: the policy's
    fused step where it applies (tensors kept between steps), else the model's ``predict``."""

    def __init__(self, model: Any, n_envs: int, deterministic: bool) -> None:
        self.model, self.deterministic = model, deterministic
        policy = model.policy
        self.fused = fused_collection_applies(model)
        self.state: Any = None
        if self.fused:
            shape = (policy.lstm_actor.num_layers, n_envs, policy.lstm_actor.hidden_size)
            self.state = (th.zeros(shape, device=policy.device), th.zeros(shape, device=policy.device))
        self.box = isinstance(policy.action_space, spaces.Box)

    def __call__(self, observations: Any, episode_starts: np.ndarray) -> np.ndarray:
        if not self.fused:
            actions, self.state = self.model.predict(
                observations, state=self.state, episode_start=episode_starts, deterministic=self.deterministic
            )
            return actions
        policy = self.model.policy
        starts = None
        if episode_starts.any():
            starts = th.as_tensor(episode_starts, dtype=th.float32, device=policy.device)
        with th.no_grad():
            actions, self.state = policy.act_step(
                obs_as_tensor(observations, policy.device), self.state, starts, self.deterministic
            )
        out = actions.cpu().numpy()
        if self.box:
            out = np.clip(out, policy.action_space.low, policy.action_space.high)
        return out


def run_trials(
    model: Any,
    venv: VecEnv,
    tasks: Sequence[Any],
    deterministic: bool = False,
    seed: int | None = None,
    queue: bool = True,
) -> tuple[np.ndarray, list[list[dict[str, Any]]], np.ndarray]:
    """One trial per task in the sub-envs of ``venv``, the hidden state carried through each trial.

    With trial envs that take a queued task (krazy_gym's and every env that ``RL2`` builds, see
    :func:`~sb3_meta.common.wrappers.vec_trial.next_task_setter`), the tasks run as a queue: a sub-env whose
    trial ends starts the next task's trial at once,
    so that no sub-env steps in vain while the longest trial of a batch ends (with Krazy World's early deaths,
    3/4 of the steps of an untrained policy's batch of 64 trials). Other ``VecEnv`` objects run the tasks in
    batches of ``venv.num_envs``, each batch reseeded with ``seed``. Trials are independent: where a task's
    trial runs changes the random draws, not what is estimated.

    :param model: a recurrent SB3 model (``predict`` with ``state`` and ``episode_start``); an RL2 model's
        policy takes its fused step (:meth:`~sb3_meta.rl2.policies.FastRecurrentPolicyMixin.act_step`, the
        same actions as ``predict``)
    :param venv: a ``VecEnv`` of trial envs, without a reward mask
    :param tasks: the tasks (at least one); spare sub-envs run trials that are ignored
    :param deterministic: take the policy's most likely actions instead of sampling
    :param seed: seed for the sub-envs' own randomness
    :param queue: False runs batches of ``venv.num_envs`` even where a queue is possible (the loop before the
        queue, which its benchmark times: ``python -m sb3_meta.rl2.benchmark --evaluation``)
    :return: ``episode_returns [len(tasks), episodes_per_trial]``; per task, ``[(trial_episode,
        episode_stats), ...]`` for the inner episodes that report ``episode_stats``; and ``episode_successes``
        ``[len(tasks), episodes_per_trial]``: 1.0 where some step of the episode had ``info["success"]`` true,
        0.0 where none had, NaN where the env reported no ``"success"``
    """
    tasks = list(tasks)
    if not tasks:
        raise ValueError("run_trials needs at least one task")
    if isinstance(getattr(model, "policy", None), th.nn.Module):
        native_lstm.forget_step_weights(model.policy)  # the weights may have changed since the last steps
    set_next_task = next_task_setter(venv) if queue else None
    if set_next_task is None:
        n = venv.num_envs
        parts = [_run_queue(model, venv, tasks[i : i + n], deterministic, seed, None) for i in range(0, len(tasks), n)]
        returns, successes = (np.concatenate([part[k] for part in parts]) for k in (0, 2))
        return returns, [stats for part in parts for stats in part[1]], successes
    return _run_queue(model, venv, tasks, deterministic, seed, set_next_task)


def _run_queue(
    model: Any,
    venv: VecEnv,
    tasks: list[Any],
    deterministic: bool,
    seed: int | None,
    set_next_task: Callable[[int, Any], None] | None,
) -> tuple[np.ndarray, list[list[dict[str, Any]]], np.ndarray]:
    """:func:`run_trials`' loop; without ``set_next_task``, at most ``venv.num_envs`` tasks."""
    n_envs, n_tasks = venv.num_envs, len(tasks)
    episodes_per_trial = model.episodes_per_trial
    if seed is not None:
        venv.seed(seed)
    first = tasks[:n_envs] + [tasks[0]] * (n_envs - min(n_tasks, n_envs))
    venv.set_options([{"task": task} for task in first])
    observations = venv.reset()
    returns = np.zeros((n_tasks, episodes_per_trial))
    successes = np.full((n_tasks, episodes_per_trial), np.nan)
    stats: list[list[dict[str, Any]]] = [[] for _ in range(n_tasks)]
    # running[i]: the task whose trial sub-env i plays now, queued[i]: the one it plays next (-1: none counted)
    running = np.arange(n_envs)
    running[n_tasks:] = -1
    queued = np.full(n_envs, -1)
    next_task = min(n_tasks, n_envs)

    def queue(index: int) -> None:
        nonlocal next_task
        if set_next_task is not None and next_task < n_tasks:
            set_next_task(index, tasks[next_task])
            queued[index] = next_task
            next_task += 1

    for index in range(n_envs):
        queue(index)
    act = _Actor(model, n_envs, deterministic)
    episode_starts = np.ones(n_envs, dtype=bool)
    for _ in range(MAX_TRIAL_STEPS):
        actions = act(observations, episode_starts)
        observations, rewards, dones, infos = venv.step(actions)
        for i in np.flatnonzero(running >= 0).tolist():
            task, info = running[i], infos[i]
            episode = info["trial_episode"]
            returns[task, episode] += rewards[i]
            if "success" in info:
                successes[task, episode] = np.fmax(successes[task, episode], float(bool(info["success"])))
            if "inner_episode" in info and "episode_stats" in info:
                stats[task].append({"trial_episode": episode, **info["episode_stats"]})
        for i in np.flatnonzero(dones).tolist():
            running[i], queued[i] = queued[i], -1
            if running[i] >= 0:
                queue(i)
        episode_starts = dones
        if (running < 0).all():
            return returns, stats, successes
    raise RuntimeError(f"A trial did not end within {MAX_TRIAL_STEPS} steps")


def trial_report(
    episode_returns: np.ndarray,
    stats: Sequence[Sequence[dict[str, Any]]],
    explore_episodes: int,
    episode_successes: np.ndarray | None = None,
) -> MetaEvalReport:
    """A :class:`MetaEvalReport` from per-episode returns: explore means over the first ``explore_episodes``
    episodes (NaN when there are none), exploit means over the rest, heuristics and success rates (from
    ``episode_successes`` of :func:`run_trials`, if the env reported any) over the exploit episodes."""
    n_tasks = episode_returns.shape[0]
    explore = episode_returns[:, :explore_episodes].mean(axis=1) if explore_episodes else np.full(n_tasks, np.nan)
    exploit_stats = [[s for s in per_task if s["trial_episode"] >= explore_episodes] for per_task in stats]
    exploit_successes = None if episode_successes is None else episode_successes[:, explore_episodes:]
    reported = exploit_successes is not None and not np.isnan(exploit_successes).all()
    success_rates = np.nanmean(exploit_successes, axis=1) if exploit_successes is not None and reported else None
    return MetaEvalReport(
        family="rl2",
        before_returns=explore,
        adapted_returns=episode_returns[:, explore_episodes:].mean(axis=1),
        episode_returns=episode_returns,
        heuristics=heuristics_from_episode_stats(exploit_stats),
        success_rates=success_rates,
    )
