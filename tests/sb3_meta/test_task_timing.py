"""Trials and episodes never mix tasks, whether an env applies ``set_task`` at once or at its next reset.

The probe envs show their current task in their observation (``ScriptedTaskEnv``'s first entry) and in their
rewards (``task_reward``), so the rollout buffer and the evaluation returns reveal any task switch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_meta import RL2, TrialWrapper, evaluate_meta_policy
from sb3_meta.common.envs.scripted import ScriptedTaskEnv
from sb3_meta.common.wrappers import VecTrialWrapper, make_trial_vec_env
from sb3_meta.zoo.wrappers import TaskPerEpisode

TINY = dict(lstm_hidden_size=8, net_arch=[8])
EPISODES = 4
LENGTH = 2


class ImmediateTaskEnv(ScriptedTaskEnv):
    """``ScriptedTaskEnv`` whose ``set_task`` takes effect at once, in the running episode (as ProMP's,
    garage's and pytorch-maml-rl's task distributions do). Reward per step: the task id."""

    def __init__(self) -> None:
        super().__init__(episode_length=LENGTH, truncated_episodes=(), task_reward=1.0)

    def set_task(self, task: int) -> None:
        super().set_task(task)
        self._task = int(task)


def deferred_env() -> ScriptedTaskEnv:
    return ScriptedTaskEnv(episode_length=LENGTH, truncated_episodes=(), task_reward=1.0)


def wrapped_immediate_env() -> gym.Env:
    from sb3_meta.common.wrappers import TaskAtReset

    return TaskAtReset(ImmediateTaskEnv())


class TaskProbe(VecEnvWrapper):
    """Records, for every step, the task each sub-env acts in (``_task`` of its env) and the trial done flags."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.tasks: list[list[Any]] = []
        self.dones: list[np.ndarray] = []

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self.tasks.append(list(self.venv.get_attr("_task")))
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        self.dones.append(dones.copy())
        return observations, rewards, dones, infos

    def trials(self, index: int) -> list[list[Any]]:
        """The tasks of the steps of each complete trial of sub-env ``index``."""
        trials, current = [], []
        for tasks, dones in zip(self.tasks, self.dones, strict=True):
            current.append(tasks[index])
            if dones[index]:
                trials.append(current)
                current = []
        return trials


def collect_one_rollout(model: RL2) -> None:
    """Fill model.rollout_buffer once, without training (training flattens it)."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs, None)
    assert model.env is not None
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)


def assert_one_task_per_trial(trials: list[list[Any]], length: int) -> None:
    assert len(trials) >= 2
    for trial in trials:
        assert len(trial) == length
        assert all(task == trial[0] for task in trial), trial
    assert any(a[0] != b[0] for a, b in zip(trials, trials[1:], strict=False)), "new tasks at trial starts"


def immediate_subproc(n_envs: int) -> VecEnv:
    return SubprocVecEnv([ImmediateTaskEnv] * n_envs, start_method="fork")


def wrapped_subproc(n_envs: int) -> VecEnv:
    return SubprocVecEnv([wrapped_immediate_env] * n_envs, start_method="fork")


def immediate_dummy(n_envs: int) -> VecEnv:
    return DummyVecEnv([ImmediateTaskEnv] * n_envs)


INNER_VEC_ENVS = {"dummy": immediate_dummy, "subproc": immediate_subproc, "subproc_task_at_reset": wrapped_subproc}


@pytest.mark.parametrize("kind", [*INNER_VEC_ENVS, "make_trial_vec_env"])
def test_one_task_per_trial_in_the_rollout_buffer(kind: str) -> None:
    n_envs, trial_length = 2, EPISODES * LENGTH
    if kind == "make_trial_vec_env":
        trial_env = make_trial_vec_env(ImmediateTaskEnv, n_envs, EPISODES, seed=0)
    else:
        inner = INNER_VEC_ENVS[kind](n_envs)
        inner.seed(0)
        trial_env = VecMonitor(VecTrialWrapper(inner, EPISODES))
    probe = TaskProbe(trial_env)
    n_steps = 5 * trial_length
    model = RL2(
        "MlpLstmPolicy",
        probe,
        episodes_per_trial=EPISODES,
        n_steps=n_steps,
        batch_size=n_steps * n_envs,
        n_epochs=1,
        policy_kwargs=TINY,
        eval_freq=0,
        seed=0,
    )
    collect_one_rollout(model)
    buffer = model.rollout_buffer
    for env in range(n_envs):
        starts = np.flatnonzero(buffer.episode_starts[:, env])
        np.testing.assert_array_equal(starts, np.arange(0, n_steps, trial_length))
        seen = buffer.observations[:, env, 0].reshape(-1, trial_length)  # the task the policy saw, per step
        np.testing.assert_array_equal(seen, np.repeat(seen[:, :1], trial_length, axis=1))
        assert len(np.unique(seen[:, 0])) > 1
        rewards = buffer.rewards[:, env].reshape(-1, trial_length)  # the task the env played, per step
        np.testing.assert_array_equal(rewards, seen)
        assert_one_task_per_trial(probe.trials(env), trial_length)
    probe.close()


@pytest.mark.parametrize("episodes_per_trial", [1, EPISODES])
@pytest.mark.parametrize("kind", [*INNER_VEC_ENVS, "make_trial_vec_env"])
def test_evaluation_plays_each_requested_task_in_every_episode(kind: str, episodes_per_trial: int) -> None:
    n_envs = 3
    model = RL2(
        "MlpLstmPolicy",
        ImmediateTaskEnv,
        episodes_per_trial=episodes_per_trial,
        explore_episodes=0,
        n_envs=n_envs,
        policy_kwargs=TINY,
        eval_freq=0,
        seed=0,
    )
    if kind == "make_trial_vec_env":
        eval_env = None  # the model's own evaluation env, built by make_trial_vec_env from the callable
    else:
        eval_env = VecMonitor(VecTrialWrapper(INNER_VEC_ENVS[kind](n_envs), episodes_per_trial))
    tasks = [101, 7, 530, 64, 999]  # two chunks of three sub-envs
    for repeat in range(2):
        report = evaluate_meta_policy(model, tasks, eval_env=eval_env)
        assert report.episode_returns is not None
        expected = np.repeat(np.array(tasks, dtype=float)[:, None] * LENGTH, episodes_per_trial, axis=1)
        np.testing.assert_array_equal(report.episode_returns, expected, err_msg=f"evaluation {repeat}")
    if eval_env is not None:
        eval_env.close()


@pytest.mark.parametrize("make_env", [ImmediateTaskEnv, deferred_env], ids=["immediate", "deferred"])
def test_single_trial_wrapper_never_mixes_tasks(make_env: Callable[[], ScriptedTaskEnv]) -> None:
    env = TrialWrapper(make_env(), EPISODES)
    trial_tasks = []
    obs, _ = env.reset(seed=3)
    for _ in range(6):
        seen = [obs[0]]
        terminated = False
        while not terminated:
            obs, reward, terminated, _, _ = env.step(0)
            assert reward == seen[0] == env.task
            seen.append(obs[0])
        assert all(task == seen[0] for task in seen[:-1]), seen
        trial_tasks.append(seen[0])
        obs, _ = env.reset()
    assert len(set(trial_tasks)) > 1


def test_krazy_gym_batched_env_one_task_per_trial_in_training_and_evaluation() -> None:
    krazy_gym = pytest.importorskip("krazy_gym")
    n_envs, episodes = 3, 2
    probe = TaskProbe(VecMonitor(VecTrialWrapper(krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=n_envs, seed=0), 2)))
    model = RL2(
        "MlpLstmPolicy",
        probe,
        episodes_per_trial=episodes,
        explore_episodes=1,
        n_steps=200,
        batch_size=600,
        n_epochs=1,
        policy_kwargs=TINY,
        eval_freq=0,
        seed=0,
    )
    collect_one_rollout(model)
    for env in range(n_envs):
        trials = probe.trials(env)
        assert len(trials) >= 2
        assert all(all(task == trial[0] for task in trial) for trial in trials)
        assert any(a[0] != b[0] for a, b in zip(trials, trials[1:], strict=False))
    eval_probe = TaskProbe(VecTrialWrapper(krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=n_envs, seed=1), episodes))
    tasks = krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=1, seed=5).env_method("sample_tasks", n_envs)[0]
    evaluate_meta_policy(model, tasks, trials_per_task=1, eval_env=eval_probe)  # sub-env i plays tasks[i] first
    for env, task in enumerate(tasks):
        steps = eval_probe.trials(env)[0]
        assert all(played == task for played in steps)
    probe.close()


@pytest.mark.parametrize("kind", ["dummy", "subproc"])
def test_task_per_episode_never_switches_inside_an_episode(kind: str) -> None:
    inner = immediate_dummy(2) if kind == "dummy" else immediate_subproc(2)
    inner.seed(4)
    venv = TaskPerEpisode(inner)
    observations = venv.reset()
    episodes: list[list[float]] = [[], []]
    for _ in range(6 * LENGTH):
        played = list(venv.get_attr("_task"))
        np.testing.assert_array_equal(np.asarray(observations)[:, 0], played)
        assert played == venv.tasks
        observations, rewards, dones, _ = venv.step(np.zeros(2, dtype=np.int64))
        for index in range(2):
            episodes[index].append(float(rewards[index]))
            np.testing.assert_array_equal(rewards[index], played[index])
        assert dones.all() == (len(episodes[0]) % LENGTH == 0)
    for rewards_of_env in episodes:
        per_episode = np.array(rewards_of_env).reshape(-1, LENGTH)
        np.testing.assert_array_equal(per_episode, np.repeat(per_episode[:, :1], LENGTH, axis=1))
        assert len(np.unique(per_episode[:, 0])) > 1
    venv.close()


def test_dummy_vec_env_sub_envs_get_a_task_at_reset_layer_once() -> None:
    from sb3_meta.common.wrappers import TaskAtReset

    inner = DummyVecEnv([ImmediateTaskEnv, wrapped_immediate_env])
    VecTrialWrapper(inner, 2)
    VecTrialWrapper(inner, 2)
    assert all(isinstance(env, TaskAtReset) and not isinstance(env.env, TaskAtReset) for env in inner.envs)
    assert inner.env_method("sample_tasks", 1)  # the protocol still reaches the env


def test_task_at_reset_holds_the_task_until_the_next_reset() -> None:
    from sb3_meta.common.wrappers import TaskAtReset

    inner = ImmediateTaskEnv()
    env = TaskAtReset(inner)
    env.reset(seed=0)
    first = inner._task
    env.set_task(first + 1)
    env.set_task(first + 2)  # the last request counts
    assert env.step(0)[0][0] == first, "the running episode keeps its task"
    obs, _ = env.reset()
    assert obs[0] == first + 2 and inner._task == first + 2
    obs, _ = env.reset()
    assert obs[0] == first + 2, "no request: the env's own rule (here: the task stays)"
    with pytest.raises(TypeError, match="sample_tasks"):
        TaskAtReset(gym.make("CartPole-v1"))


def test_a_vec_env_wrapper_between_unheld_sub_envs_and_the_trial_wrapper_is_refused() -> None:
    with pytest.raises(ValueError, match="TaskAtReset"):
        VecTrialWrapper(VecMonitor(immediate_subproc(1)), 2)


def test_a_vec_env_that_cannot_reset_one_sub_env_is_told_to_use_task_at_reset() -> None:
    from sb3_meta.common.envs.maml_tasks import TwoArmedBanditVecEnv

    venv = VecTrialWrapper(TwoArmedBanditVecEnv(2), 1)
    venv.reset()
    with pytest.raises(TypeError, match="TaskAtReset"):
        for _ in range(100):
            venv.step(np.zeros(2, dtype=np.int64))
