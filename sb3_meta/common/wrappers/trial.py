"""RL² trials as episodes: the gymnasium wrapper for one env of the task-distribution protocol."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sb3_meta.common.env_util import check_task_protocol
from sb3_meta.common.wrappers.trial_inputs import TrialInputs, batch_of_one, unbatch

TASK_OPTION = "task"


def check_episodes_per_trial(episodes_per_trial: int) -> None:
    """Raise ``ValueError`` unless ``episodes_per_trial`` is an integer >= 1."""
    if isinstance(episodes_per_trial, bool) or not isinstance(episodes_per_trial, int | np.integer):
        raise ValueError(f"episodes_per_trial must be an integer >= 1 (paper: 5), got {episodes_per_trial!r}")
    if episodes_per_trial < 1:
        raise ValueError(
            f"episodes_per_trial must be >= 1 (a trial holds at least one episode; paper: 5), got {episodes_per_trial}"
        )


class TaskAtReset(gym.Wrapper):
    """Makes ``set_task`` take effect at the env's next ``reset()``, whatever the env's own timing.

    ``set_task(task)`` called on this wrapper (directly, through ``get_wrapper_attr`` or through a ``VecEnv``'s
    ``env_method``) only records the task; the next ``reset()`` passes it to the env's own ``set_task`` just
    before resetting it. An env that applies ``set_task`` at once thus keeps its current episode's task, and
    an env that already defers it behaves exactly as without the wrapper (provided its ``set_task`` only
    records the task: the call happens later, that is all). Several requests before one reset: the last one
    counts. ``sample_tasks`` and everything else reach the env unchanged; ``env.unwrapped.set_task`` bypasses
    the wrapper. :class:`~sb3_meta.common.wrappers.VecTrialWrapper` puts it around the sub-envs of a
    ``DummyVecEnv`` itself; wrap the envs of a ``SubprocVecEnv`` (inside the worker's env factory) to avoid its
    extra reset per trial.

    :param env: an env of the task-distribution protocol
    """

    def __init__(self, env: gym.Env) -> None:
        check_task_protocol(env)
        super().__init__(env)
        self._pending_task: Any = None
        self._has_pending_task = False

    def set_task(self, task: Any) -> None:
        """Record ``task`` for the next ``reset()``."""
        self._pending_task, self._has_pending_task = task, True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if self._has_pending_task:
            task, self._pending_task, self._has_pending_task = self._pending_task, None, False
            self.env.get_wrapper_attr("set_task")(task)
        return self.env.reset(seed=seed, options=options)


class TrialWrapper(gym.Wrapper):
    """One episode of this env is one RL² trial (Duan et al., 2016; Stadie, Yang et al., 2018, Sec. 3, E-RL²).

    A trial is ``episodes_per_trial`` inner episodes of one task. Every trial starts with a new task drawn
    with ``env.unwrapped.sample_tasks(1)`` (``reset(options={"task": task})`` fixes it instead); the wrapper
    resets the inner episodes itself, so a recurrent learner keeps its hidden state, its sequences and its
    returns across them and cuts them only between trials. The observation is the RL² input
    x_t = [o_t, a_{t-1}, r_{t-1}, d_{t-1}] (previous action one-hot for discrete actions; d marks that the
    previous step ended an inner episode, by termination or by truncation; all three are zero at a trial's
    start): a flat float32 vector for flat observations, a ``Dict`` for images and dict observations (see
    :class:`~sb3_meta.common.wrappers.trial_inputs.TrialInputs`).

    The end of a trial is reported as ``terminated`` (nothing is bootstrapped past it: the next trial is
    another task). ``info`` carries, at every step, ``trial_episode`` (index of the inner episode the step
    belongs to) and, at the last step of an inner episode, ``inner_terminated``, ``inner_truncated``
    (truncated and not terminated, SB3's ``TimeLimit.truncated`` convention), ``inner_episode``
    (``{"r": return, "l": length}``) and ``inner_terminal_observation``. An inner ``info["episode"]`` (from a
    ``Monitor`` inside) is dropped, so that SB3 logs trials only. The inner info of the step is kept; the
    info of the inner resets is not.

    The wrapper calls the env's ``set_task`` only immediately before an inner ``reset()`` that starts a trial,
    so a trial never mixes tasks, whether the env applies ``set_task`` at once or at its next reset. The next
    trial's task is drawn when the last inner episode of a trial starts, which lets
    :class:`~sb3_meta.common.wrappers.VecTrialWrapper` (which must request it before the inner auto-reset)
    draw the same tasks in the same order. A ``reset(seed=...)`` first resets the inner env with that seed
    (which seeds its task stream), then draws the trial's task. :meth:`set_next_task` fixes the next trial's
    task instead (RL²'s evaluation queues its held-out tasks this way).

    :param env: an env of the task-distribution protocol (``sample_tasks`` and ``set_task``)
    :param episodes_per_trial: number of inner episodes per trial (paper: 5)
    """

    def __init__(self, env: gym.Env, episodes_per_trial: int = 5) -> None:
        check_task_protocol(env)
        check_episodes_per_trial(episodes_per_trial)
        super().__init__(env)
        self.episodes_per_trial = int(episodes_per_trial)
        self.inputs = TrialInputs(env.observation_space, env.action_space)
        self.observation_space = self.inputs.observation_space
        self.task: Any = None
        self._next_task: Any = None
        self._has_next_task = False  # the next trial's task is known (drawn, or set by set_next_task)
        self._episode_index = 0
        self._episode_return = 0.0
        self._episode_length = 0
        self._zero_action = np.zeros((1, self.inputs.action_dim), dtype=np.float32)

    def set_next_task(self, task: Any) -> None:
        """Play ``task`` in the trial after the current one, instead of a task drawn from the env's stream
        (once; a ``reset(options={"task": ...})`` or a seeded reset before that trial starts drops it)."""
        self._next_task, self._has_next_task = task, True

    def _draw_next_task(self) -> None:
        """Draw the next trial's task from the env's stream, unless it is already known."""
        if not self._has_next_task:
            self._next_task = self.env.unwrapped.sample_tasks(1)[0]  # type: ignore[attr-defined]
            self._has_next_task = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        inner_options = dict(options or {})
        has_task = TASK_OPTION in inner_options
        task = inner_options.pop(TASK_OPTION, None)
        if seed is not None:
            self.env.reset(seed=seed)
            self._has_next_task = False
        if not has_task:
            self._draw_next_task()
            task = self._next_task
        self._has_next_task = False
        self.env.unwrapped.set_task(task)  # type: ignore[attr-defined]
        observation, info = self.env.reset(options=inner_options or None)
        self.task = task
        self._episode_index, self._episode_return, self._episode_length = 0, 0.0, 0
        if self.episodes_per_trial == 1:
            self._draw_next_task()
        trial_obs = self.inputs.build(batch_of_one(observation), self._zero_action, np.zeros(1), np.zeros(1))
        return unbatch(trial_obs), {**info, "trial_episode": 0}

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, inner_info = self.env.step(action)
        # Accumulate as SB3's vector envs store rewards (float32), so that VecTrialWrapper matches exactly.
        reward_value = float(np.float32(reward))
        info = {key: value for key, value in inner_info.items() if key != "episode"}
        info["trial_episode"] = self._episode_index
        self._episode_return += reward_value
        self._episode_length += 1
        prev_action = self.inputs.encode_actions(batch_of_one(action))
        trial_end = False
        if terminated or truncated:
            info["inner_terminated"] = bool(terminated)
            info["inner_truncated"] = bool(truncated and not terminated)
            info["inner_episode"] = {"r": self._episode_return, "l": self._episode_length}
            info["inner_terminal_observation"] = observation
            self._episode_index += 1
            self._episode_return, self._episode_length = 0.0, 0
            trial_end = self._episode_index == self.episodes_per_trial
            if not trial_end:
                observation, _ = self.env.reset()
                if self._episode_index == self.episodes_per_trial - 1:
                    self._draw_next_task()
        boundary = np.ones(1) if (terminated or truncated) else np.zeros(1)
        trial_obs = self.inputs.build(batch_of_one(observation), prev_action, np.array([reward_value]), boundary)
        return unbatch(trial_obs), reward_value, trial_end, False, info
