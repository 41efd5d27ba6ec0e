"""RL² trials on a whole SB3 ``VecEnv`` at once, and E-RL²'s reward mask."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_meta.common.env_util import check_vec_env_task_protocol, make_task_vec_env
from sb3_meta.common.wrappers.trial import TASK_OPTION, TaskAtReset, TrialWrapper, check_episodes_per_trial
from sb3_meta.common.wrappers.trial_inputs import TrialInputs, batch_of_one, unbatch


def _put_observation(observations: VecEnvObs, index: int, observation: Any) -> None:
    if isinstance(observations, dict):
        for key, value in observations.items():
            value[index] = observation[key]
    elif isinstance(observations, tuple):
        for value, part in zip(observations, observation, strict=True):
            value[index] = part
    else:
        observations[index] = observation


class SubEnvTasks:
    """Starts the next episode of each sub-env of a ``VecEnv`` on a requested task, whatever the timing of its
    ``set_task`` (at once or at the next reset): the layer under the trial wrappers and ``TaskPerEpisode``.

    :meth:`request` asks for the task of a sub-env's next episode while its current one runs. A sub-env that
    holds the request until its next reset gets it through ``env_method("set_task", ...)`` at once, so that the
    ``VecEnv``'s auto-reset starts the new task: the sub-envs of a ``VecEnv`` with ``defers_set_task = True``
    (krazy_gym's batched envs), sub-envs wrapped in :class:`~sb3_meta.common.wrappers.TaskAtReset`, and the
    sub-envs of a ``DummyVecEnv``, which this puts in a ``TaskAtReset`` in place. Any other sub-env (a
    ``SubprocVecEnv``'s, say) keeps the request here; :meth:`restart`, called after the step that ended its
    episode, then sets the task and resets that sub-env once more (``env_method("reset", ...)``), whose
    observation replaces the auto-reset's. That needs the ``VecEnv`` itself, not a wrapper that changes observations.

    :param venv: a ``VecEnv`` of envs of the task-distribution protocol
    :param owner: the name of the wrapper using it, for error messages
    """

    def __init__(self, venv: VecEnv, owner: str) -> None:
        self.venv = venv
        base = venv.unwrapped
        n = venv.num_envs
        if getattr(base, "defers_set_task", False) is True:  # see sb3_meta.common.vec_env_registry
            self.held = np.ones(n, dtype=bool)
        elif isinstance(base, DummyVecEnv):
            for index, env in enumerate(base.envs):
                if not is_wrapped(env, TaskAtReset):
                    base.envs[index] = TaskAtReset(env)
            self.held = np.ones(n, dtype=bool)
        else:
            self.held = np.asarray(venv.env_is_wrapped(TaskAtReset), dtype=bool)
        if not self.held.all() and isinstance(venv, VecEnvWrapper):
            raise ValueError(
                f"{owner} needs sub-envs whose task changes only at a reset: wrap each sub-env in "
                "sb3_meta.common.wrappers.TaskAtReset (inside its env factory), or put the VecEnvWrapper "
                f"{type(venv).__name__} outside {owner}"
            )
        self._pending: list[Any] = [None] * n
        self._has_pending = np.zeros(n, dtype=bool)

    def set_before_reset(self, index: int, task: Any) -> None:
        """Set the task of sub-env ``index`` now: the caller resets the ``VecEnv`` next."""
        self._pending[index], self._has_pending[index] = None, False
        self.venv.env_method("set_task", task, indices=[index])

    def request(self, index: int, task: Any) -> None:
        """Ask for ``task`` in the episode of sub-env ``index`` that follows its current one."""
        if self.held[index]:
            self.venv.env_method("set_task", task, indices=[index])
        else:
            self._pending[index], self._has_pending[index] = task, True

    def restart(self, index: int, observations: VecEnvObs) -> None:
        """After a step that ended an episode of sub-env ``index``: start the requested task if it is not
        started yet, writing the new first observation into ``observations``."""
        if not self._has_pending[index]:
            return
        task, self._pending[index], self._has_pending[index] = self._pending[index], None, False
        self.venv.env_method("set_task", task, indices=[index])
        try:
            observation, _ = self.venv.env_method("reset", indices=[index])[0]
        except AttributeError as error:
            raise TypeError(
                f"{type(self.venv).__name__} cannot reset one sub-env (env_method('reset')), which a task change "
                "needs when its set_task timing is unknown: wrap each sub-env in "
                "sb3_meta.common.wrappers.TaskAtReset"
            ) from error
        _put_observation(observations, index, observation)


class VecTrialWrapper(VecEnvWrapper):
    """:class:`~sb3_meta.common.wrappers.TrialWrapper` for every sub-env of a ``VecEnv``, in batch.

    Made for natively batched envs such as ``krazy_gym.make_vec_env``, whose sub-envs cannot be wrapped one
    by one. It returns exactly what a ``DummyVecEnv`` of ``TrialWrapper`` envs returns (observations,
    rewards, dones and the info keys documented there), given sub-envs seeded alike: the inner auto-reset
    starts the next inner episode, and the next trial's task is requested when a trial's last inner episode
    starts, so that the inner auto-reset at the trial's end already starts the new task. A trial never mixes
    tasks, whether the sub-envs apply ``set_task`` at once or at their next reset: see :class:`SubEnvTasks`
    (the sub-envs of a ``DummyVecEnv`` are put in a :class:`~sb3_meta.common.wrappers.TaskAtReset` in place;
    those of a ``SubprocVecEnv`` not so wrapped are reset once more at each trial's start, which may draw
    from their random streams and then departs from ``TrialWrapper``'s numbers). ``set_options([{"task":
    task}, ...])`` fixes the tasks of the trials that the next ``reset()`` starts, :meth:`set_next_task` the
    task of one sub-env's next trial.

    :param venv: a ``VecEnv`` whose sub-envs follow the task-distribution protocol, with SB3's auto-reset
        (``terminal_observation`` and ``TimeLimit.truncated`` in ``info``)
    :param episodes_per_trial: number of inner episodes per trial (paper: 5)
    """

    def __init__(self, venv: VecEnv, episodes_per_trial: int = 5) -> None:
        check_vec_env_task_protocol(venv)
        check_episodes_per_trial(episodes_per_trial)
        self.inputs = TrialInputs(venv.observation_space, venv.action_space)
        super().__init__(venv, observation_space=self.inputs.observation_space)
        self.episodes_per_trial = int(episodes_per_trial)
        n = self.num_envs
        self.tasks: list[Any] = [None] * n
        self._next_tasks: list[Any] = [None] * n
        self._has_next_task = np.zeros(n, dtype=bool)  # the next trial's task is known (drawn or set)
        self._episode_index = np.zeros(n, dtype=np.int64)
        self._episode_returns = np.zeros(n, dtype=np.float64)
        self._episode_lengths = np.zeros(n, dtype=np.int64)
        self._trial_tasks: list[tuple[bool, Any]] = [(False, None)] * n
        self._inner_options: list[dict[str, Any]] = [{} for _ in range(n)]
        self._seeded = False
        self._actions: np.ndarray | None = None
        self.sub_env_tasks = SubEnvTasks(venv, type(self).__name__)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seeded = True
        return self.venv.seed(seed)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # A Monitor inside records inner episodes, whose "episode" entries this wrapper drops: trials are
        # not monitored until a VecMonitor is put around it.
        if wrapper_class is Monitor:
            return [False for _ in self._get_indices(indices)]
        return self.venv.env_is_wrapped(wrapper_class, indices)

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        if options is None:
            options = {}
        per_env = [dict(options) for _ in range(self.num_envs)] if isinstance(options, dict) else list(options)
        self._trial_tasks = [(TASK_OPTION in opts, opts.get(TASK_OPTION)) for opts in per_env]
        self._inner_options = [{k: v for k, v in opts.items() if k != TASK_OPTION} for opts in per_env]

    def set_next_task(self, index: int, task: Any) -> None:
        """Play ``task`` in the trial of sub-env ``index`` after its current one, instead of a task drawn from
        its stream (once; as :meth:`sb3_meta.common.wrappers.TrialWrapper.set_next_task`)."""
        self._next_tasks[index], self._has_next_task[index] = task, True
        if self._episode_index[index] == self.episodes_per_trial - 1:  # the last episode runs: requested already
            self.sub_env_tasks.request(index, task)

    def _sample_task(self, index: int) -> Any:
        return self.venv.env_method("sample_tasks", 1, indices=[index])[0][0]

    def _next_task(self, index: int) -> Any:
        """The next trial's task of sub-env ``index``, drawn from its stream unless it is already known."""
        if not self._has_next_task[index]:
            self._next_tasks[index], self._has_next_task[index] = self._sample_task(index), True
        return self._next_tasks[index]

    def _draw_next_task(self, index: int) -> None:
        """At the start of a trial's last episode: ask the sub-env for the next trial's task."""
        self.sub_env_tasks.request(index, self._next_task(index))

    def reset(self) -> VecEnvObs:
        if self._seeded:
            # As TrialWrapper.reset(seed=...): the seeded inner reset seeds each sub-env's task stream.
            self.venv.reset()
            self._has_next_task[:] = False
            self._seeded = False
        for i in range(self.num_envs):
            has_task, task = self._trial_tasks[i]
            if not has_task:
                task = self._next_task(i)
            self.sub_env_tasks.set_before_reset(i, task)
            self.tasks[i] = task
        self._has_next_task[:] = False
        self._trial_tasks = [(False, None)] * self.num_envs
        if any(self._inner_options):
            self.venv.set_options(self._inner_options)
        self._inner_options = [{} for _ in range(self.num_envs)]
        observations = self.venv.reset()
        self._episode_index[:] = 0
        self._episode_returns[:] = 0.0
        self._episode_lengths[:] = 0
        if self.episodes_per_trial == 1:
            for i in range(self.num_envs):
                self._draw_next_task(i)
        zeros = np.zeros(self.num_envs)
        return self.inputs.build(observations, np.zeros((self.num_envs, self.inputs.action_dim)), zeros, zeros)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, inner_infos = self.venv.step_wait()
        prev_actions = self.inputs.encode_actions(self._actions)
        self._episode_returns += rewards
        self._episode_lengths += 1
        # each inner info without its "episode" entry (SB3 logs trials only), the same key order as before
        infos: list[dict[str, Any]] = [
            {**inner_info, "trial_episode": index, "TimeLimit.truncated": False}
            for inner_info, index in zip(inner_infos, self._episode_index.tolist(), strict=True)
        ]
        for info in infos:
            if "episode" in info:
                del info["episode"]
        trial_dones = np.zeros(self.num_envs, dtype=bool)
        for i in np.flatnonzero(dones).tolist():
            info = infos[i]
            truncated = bool(inner_infos[i].get("TimeLimit.truncated", False))
            info["inner_terminated"] = not truncated
            info["inner_truncated"] = truncated
            info["inner_episode"] = {"r": float(self._episode_returns[i]), "l": int(self._episode_lengths[i])}
            terminal = info.pop("terminal_observation")
            info["inner_terminal_observation"] = terminal
            self._episode_index[i] += 1
            self._episode_returns[i], self._episode_lengths[i] = 0.0, 0
            if self._episode_index[i] == self.episodes_per_trial:
                trial_dones[i] = True
                last = self.inputs.build(
                    batch_of_one(terminal), prev_actions[i : i + 1], rewards[i : i + 1], np.ones(1)
                )
                info["terminal_observation"] = unbatch(last)
                self._episode_index[i] = 0
                self.tasks[i] = self._next_tasks[i]
                self._has_next_task[i] = False
                self.sub_env_tasks.restart(i, observations)
            if self._episode_index[i] == self.episodes_per_trial - 1:
                self._draw_next_task(i)
        # At a trial's start the previous action, reward and boundary flag are zeros.
        carried = (~trial_dones).astype(np.float32)
        trial_obs = self.inputs.build(
            observations, prev_actions * carried[:, None], rewards * carried, dones.astype(np.float32) * carried
        )
        return trial_obs, rewards, trial_dones, infos


class VecExploreRewardMask(VecEnvWrapper):
    """E-RL² (Stadie, Yang et al., 2018, Sec. 3.3): rewards of explore episodes count as zero for learning.

    Zeroes the reward of every step whose ``info["trial_episode"] < explore_episodes``, so that the returns
    and advantages the learner computes are R(x_i) = Σ_{j≥i} γ^{j−i} r_j χ_E(x_j), with χ_E = 0 in the first
    ``explore_episodes`` episodes of each trial and 1 after. Install it outside the trial envs and outside
    their ``Monitor``: the policy's input (built inside by the trial wrapper) and the logged returns keep the
    true rewards.

    :param venv: a ``VecEnv`` of trial envs (``TrialWrapper`` sub-envs or a ``VecTrialWrapper``)
    :param explore_episodes: number of leading explore episodes per trial whose rewards are masked (paper: 3)
    """

    def __init__(self, venv: VecEnv, explore_episodes: int) -> None:
        if explore_episodes < 0:
            raise ValueError(f"explore_episodes must be >= 0, got {explore_episodes}")
        super().__init__(venv)
        self.explore_episodes = int(explore_episodes)

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        try:
            explore = np.array([info["trial_episode"] < self.explore_episodes for info in infos])
        except KeyError:
            raise RuntimeError(
                "VecExploreRewardMask needs trial envs inside it (TrialWrapper or VecTrialWrapper): "
                "info['trial_episode'] is missing"
            ) from None
        return observations, np.where(explore, 0.0, rewards).astype(rewards.dtype), dones, infos


def make_trial_vec_env(
    env: str | Callable[[], gym.Env],
    n_envs: int,
    episodes_per_trial: int,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> VecEnv:
    """``n_envs`` trial envs from an env id or a callable, with a ``VecMonitor`` that logs trial returns.

    An id with a batched env (krazy_gym's ids) gives it under a :class:`VecTrialWrapper`; anything else a
    ``DummyVecEnv`` of protocol envs under the same wrapper, which behaves exactly as a ``DummyVecEnv`` of
    :class:`~sb3_meta.common.wrappers.TrialWrapper` envs. Sub-env ``i`` is seeded with ``seed + i``.
    """
    inner = make_task_vec_env(env, n_envs, seed=seed, env_kwargs=env_kwargs)
    return VecMonitor(VecTrialWrapper(inner, episodes_per_trial))


def _trial_layer(venv: VecEnv) -> VecEnv | None:
    """The :class:`VecTrialWrapper` in the chain of ``venv``, else the ``VecEnv`` under its wrappers if every
    sub-env is a ``TrialWrapper`` env, else None."""
    current: VecEnv = venv
    while isinstance(current, VecEnvWrapper):
        if isinstance(current, VecTrialWrapper):
            return current
        current = current.venv
    try:
        wrapped = current.env_is_wrapped(TrialWrapper)
    except (AttributeError, NotImplementedError):
        return None
    return current if all(wrapped) else None


def trial_episodes_of(venv: VecEnv) -> int | None:
    """``episodes_per_trial`` of a ``VecEnv`` of trial envs, or None if its sub-envs are not trial envs."""
    layer = _trial_layer(venv)
    if isinstance(layer, VecTrialWrapper):
        return layer.episodes_per_trial
    return None if layer is None else int(layer.get_attr("episodes_per_trial", indices=[0])[0])


def next_task_setter(venv: VecEnv) -> Callable[[int, Any], None] | None:
    """``set(index, task)``: the next trial of sub-env ``index`` plays ``task`` (``set_next_task``), for a
    ``VecEnv`` of trial envs (a :class:`VecTrialWrapper` in its chain, or ``TrialWrapper`` sub-envs); None
    for other envs."""
    layer = _trial_layer(venv)
    if layer is None:
        return None
    if isinstance(layer, VecTrialWrapper):
        return layer.set_next_task
    base = layer  # a VecEnv of TrialWrapper envs

    def set_next_task(index: int, task: Any) -> None:
        base.env_method("set_next_task", task, indices=[index])

    return set_next_task


def without_reward_mask(venv: VecEnv) -> VecEnv:
    """``venv`` without the ``VecExploreRewardMask`` wrappers at its top."""
    while isinstance(venv, VecExploreRewardMask):
        venv = venv.venv
    return venv
