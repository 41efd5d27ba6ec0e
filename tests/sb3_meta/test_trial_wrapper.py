"""TrialWrapper, VecTrialWrapper and the E-RL² reward mask, on scripted envs, the bandit and Krazy World."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_meta import TrialWrapper
from sb3_meta.common.envs.bandit import HiddenArmBanditEnv
from sb3_meta.common.envs.scripted import ScriptedTaskEnv
from sb3_meta.common.wrappers import VecExploreRewardMask, VecTrialWrapper
from tests.sb3_meta.test_task_timing import ImmediateTaskEnv

COMPARED_INFO_KEYS = (
    "trial_episode",
    "inner_terminated",
    "inner_truncated",
    "inner_episode",
    "episode_stats",
    "TimeLimit.truncated",
    "scripted_step",
)


class DictScriptedEnv(ScriptedTaskEnv):
    """ScriptedTaskEnv with a dict observation."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.observation_space = spaces.Dict({"state": spaces.Box(-np.inf, np.inf, (3,), dtype=np.float32)})

    def _observation(self) -> dict[str, np.ndarray]:  # type: ignore[override]
        return {"state": super()._observation()}


class ImageScriptedEnv(ScriptedTaskEnv):
    """ScriptedTaskEnv with a uint8 image observation, as small as NatureCNN accepts (the state in pixel 0)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.observation_space = spaces.Box(0, 255, (36, 36, 3), dtype=np.uint8)

    def _observation(self) -> np.ndarray:  # type: ignore[override]
        image = np.zeros((36, 36, 3), dtype=np.uint8)
        image[0, 0, 0], image[0, 0, 1], image[0, 0, 2] = self._task % 256, self._episode, self._step
        return image


def test_trial_observation_and_boundaries() -> None:
    env = TrialWrapper(
        ScriptedTaskEnv(episode_length=2, reward_table=[[1, 2], [3, 4]], truncated_episodes=(1,)), episodes_per_trial=3
    )
    obs, info = env.reset(seed=0)
    task = obs[0]
    # [task, episode, step | one-hot previous action (3) | previous reward | boundary]: zeros at the trial start.
    np.testing.assert_array_equal(obs[1:], np.zeros(7))
    assert info["trial_episode"] == 0
    expected_flags, expected_rewards, seen_truncation = [], [], False
    for t in range(6):
        action = t % 3
        obs, reward, terminated, truncated, info = env.step(action)
        episode_ends = t % 2 == 1
        assert obs[0] == task, "the task stays fixed within a trial"
        np.testing.assert_array_equal(obs[3:6], np.eye(3)[action])
        assert obs[6] == reward == [1, 2, 3, 4][t % 4]
        assert obs[7] == float(episode_ends), "boundary flag after termination and truncation alike"
        assert info["trial_episode"] == t // 2
        assert not truncated
        assert terminated == (t == 5), "only the trial's end is reported, as a termination"
        if episode_ends:
            assert info["inner_truncated"] == (t == 3) and info["inner_terminated"] == (t != 3)
            seen_truncation |= info["inner_truncated"]
            assert info["inner_episode"] == {"r": [3.0, 7.0][(t // 2) % 2], "l": 2}
            if t < 5:
                assert obs[1] == t // 2 + 1 and obs[2] == 0, "the wrapper reset the inner episode itself"
        expected_flags.append(episode_ends)
        expected_rewards.append(reward)
    assert seen_truncation
    obs, _ = env.reset()
    assert obs[0] != task, "a new task at every trial start"
    np.testing.assert_array_equal(obs[1:], np.zeros(7))


def test_trial_end_after_inner_truncation_is_a_termination() -> None:
    env = TrialWrapper(ScriptedTaskEnv(episode_length=1, truncated_episodes=(1,)), episodes_per_trial=2)
    env.reset(seed=1)
    env.step(0)
    _, _, terminated, truncated, info = env.step(0)
    assert terminated and not truncated
    assert info["inner_truncated"] and not info["inner_terminated"]


def test_reset_task_option_fixes_the_trial_task() -> None:
    env = TrialWrapper(ScriptedTaskEnv(episode_length=1), episodes_per_trial=2)
    for task in (17, 3, 17):
        obs, _ = env.reset(options={"task": task})
        assert obs[0] == task and env.task == task
        obs, *_ = env.step(0)
        assert obs[0] == task
    tasks = set()
    env.reset(seed=5)
    for _ in range(20):
        _, _, terminated, _, _ = env.step(0)
        if terminated:
            obs, _ = env.reset()
            tasks.add(float(obs[0]))
    assert len(tasks) > 5, "trials draw their tasks through sample_tasks"


def test_seeded_reset_is_reproducible() -> None:
    def trial(seed: int) -> list[float]:
        env = TrialWrapper(HiddenArmBanditEnv(), episodes_per_trial=6)
        env.reset(seed=seed)
        return [env.step(a % 4)[1] for a in range(6)] + [env.task]

    assert trial(3) == trial(3)
    assert any(trial(3) != trial(s) for s in range(4, 10))


@pytest.mark.parametrize("make_env", [HiddenArmBanditEnv, DictScriptedEnv, ImageScriptedEnv])
def test_check_env(make_env: Callable[[], gym.Env]) -> None:
    check_env(TrialWrapper(make_env(), episodes_per_trial=2), warn=False)


def test_dict_and_image_observations() -> None:
    dict_env = TrialWrapper(DictScriptedEnv(), episodes_per_trial=2)
    assert set(dict_env.observation_space.spaces) == {"state", "prev_action", "prev_reward", "episode_boundary"}
    image_env = TrialWrapper(ImageScriptedEnv(episode_length=1), episodes_per_trial=2)
    obs, _ = image_env.reset(seed=0)
    assert obs["observation"].dtype == np.uint8 and obs["observation"].shape == (36, 36, 3)
    obs, *_ = image_env.step(2)
    np.testing.assert_array_equal(obs["prev_action"], [0, 0, 1])
    assert obs["episode_boundary"][0] == 1.0 and obs["observation"][0, 0, 1] == 1


def test_box_actions_are_passed_raw() -> None:
    class BoxActionEnv(ScriptedTaskEnv):
        def __init__(self) -> None:
            super().__init__()
            self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    env = TrialWrapper(BoxActionEnv(), episodes_per_trial=2)
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.25, -0.5], dtype=np.float32))
    np.testing.assert_array_equal(obs[3:5], [0.25, -0.5])


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="episodes_per_trial"):
        TrialWrapper(HiddenArmBanditEnv(), episodes_per_trial=0)
    with pytest.raises(TypeError, match="sample_tasks"):
        TrialWrapper(gym.make("CartPole-v1"), episodes_per_trial=2)
    with pytest.raises(ValueError, match="rename"):
        TrialWrapper(DictEnvWithClash(), episodes_per_trial=2)


class DictEnvWithClash(DictScriptedEnv):
    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Dict({"prev_reward": spaces.Box(0, 1, (1,))})


def _assert_same_steps(reference: VecEnv, batched: VecEnv, n_steps: int, n_actions: int, seed: int) -> int:
    """Step both with the same random actions; assert identical observations, rewards, dones, infos."""
    rng = np.random.default_rng(seed)
    first_ref, first_batched = reference.reset(), batched.reset()
    _assert_equal_obs(first_ref, first_batched)
    trials = 0
    for _ in range(n_steps):
        actions = rng.integers(n_actions, size=reference.num_envs)
        obs_r, rew_r, done_r, infos_r = reference.step(actions)
        obs_b, rew_b, done_b, infos_b = batched.step(actions)
        _assert_equal_obs(obs_r, obs_b)
        np.testing.assert_array_equal(rew_r, rew_b)
        np.testing.assert_array_equal(done_r, done_b)
        for info_r, info_b in zip(infos_r, infos_b, strict=True):
            for key in COMPARED_INFO_KEYS:
                assert (key in info_r) == (key in info_b), key
                if key in info_r:
                    assert info_r[key] == info_b[key], key
            for key in ("terminal_observation", "inner_terminal_observation"):
                assert (key in info_r) == (key in info_b), key
                if key in info_r:
                    _assert_equal_obs(info_r[key], info_b[key])
        trials += int(done_r.sum())
    return trials


def _assert_equal_obs(a: Any, b: Any) -> None:
    if isinstance(a, dict):
        assert set(a) == set(b)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("episodes_per_trial", [1, 3])
@pytest.mark.parametrize(
    "make_env",
    [
        lambda: ScriptedTaskEnv(episode_length=2, reward_table=[[0.5, -1.0], [2.0, 0.25]]),
        lambda: HiddenArmBanditEnv(best_arm_probability=0.6, other_arm_probability=0.2, pulls_per_episode=2),
        DictScriptedEnv,
        ImmediateTaskEnv,
    ],
)
def test_vec_trial_wrapper_matches_dummy_vec_env(make_env: Callable[[], gym.Env], episodes_per_trial: int) -> None:
    reference = DummyVecEnv([lambda: TrialWrapper(make_env(), episodes_per_trial) for _ in range(3)])
    batched = VecTrialWrapper(DummyVecEnv([make_env for _ in range(3)]), episodes_per_trial)
    reference.seed(11)
    batched.seed(11)
    assert _assert_same_steps(reference, batched, 120, 3, seed=0) > 10
    # Fixed tasks through reset options, without reseeding.
    for venv in (reference, batched):
        venv.set_options([{"task": 2}, {"task": 0}, {"task": 1}])
    assert _assert_same_steps(reference, batched, 40, 3, seed=1) > 3


@pytest.mark.parametrize("inner", ["batched", "dummy"])
def test_vec_trial_wrapper_matches_dummy_vec_env_on_krazy_world(inner: str) -> None:
    # Krazy World defers set_task itself: the TaskAtReset layer a DummyVecEnv gets changes none of its numbers.
    krazy_gym = pytest.importorskip("krazy_gym")
    reference = DummyVecEnv([lambda: TrialWrapper(gym.make("KrazyWorld-v0"), 3) for _ in range(4)])
    reference.seed(7)
    if inner == "batched":
        batched = VecTrialWrapper(krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=4, seed=7, step_info=True), 3)
    else:
        batched = VecTrialWrapper(DummyVecEnv([lambda: gym.make("KrazyWorld-v0")] * 4), 3)
    batched.seed(7)
    assert _assert_same_steps(reference, batched, 600, 4, seed=0) > 20


def test_explore_reward_mask() -> None:
    table = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    venv = VecExploreRewardMask(
        VecTrialWrapper(DummyVecEnv([lambda: ScriptedTaskEnv(episode_length=2, reward_table=table)]), 3), 2
    )
    venv.seed(0)
    obs = venv.reset()
    rewards, prev_rewards = [], []
    for _ in range(6):
        obs, reward, _, _ = venv.step(np.zeros(1, dtype=np.int64))
        rewards.append(float(reward[0]))
        prev_rewards.append(float(obs[0, -2]))
    assert rewards == [0.0, 0.0, 0.0, 0.0, 5.0, 6.0]
    assert prev_rewards[:5] == [1.0, 2.0, 3.0, 4.0, 5.0], "the policy's input keeps the true rewards"
    with pytest.raises(RuntimeError, match="trial envs"):
        bare = VecExploreRewardMask(DummyVecEnv([ScriptedTaskEnv]), 1)
        bare.reset()
        bare.step(np.zeros(1, dtype=np.int64))


class ImmediateDictEnv(DictScriptedEnv):
    """DictScriptedEnv whose set_task takes effect at once."""

    def set_task(self, task: int) -> None:
        super().set_task(task)
        self._task = int(task)


@pytest.mark.parametrize("make_env", [ImmediateTaskEnv, ImmediateDictEnv])
def test_vec_trial_wrapper_on_subproc_vec_env_matches_dummy_vec_env(make_env: Callable[[], gym.Env]) -> None:
    # Sub-envs out of reach of a TaskAtReset: each trial's first reset is redone on the new task. The scripted
    # envs draw nothing at reset, so the numbers are still TrialWrapper's.
    reference = DummyVecEnv([lambda: TrialWrapper(make_env(), 3) for _ in range(2)])
    subproc = VecTrialWrapper(SubprocVecEnv([make_env] * 2, start_method="fork"), 3)
    assert not subproc.sub_env_tasks.held.any()
    reference.seed(5)
    subproc.seed(5)
    assert _assert_same_steps(reference, subproc, 60, 3, seed=2) > 6
    for venv in (reference, subproc):
        venv.set_options([{"task": 4}, {"task": 9}])
    assert _assert_same_steps(reference, subproc, 30, 3, seed=3) > 2
    subproc.close()


@pytest.mark.parametrize("episodes_per_trial", [1, 3])
def test_set_next_task_fixes_the_next_trial_in_both_wrappers(episodes_per_trial: int) -> None:
    # Queued at a trial's start (before the last episode draws) or during its last episode (replacing the draw).
    def make_env() -> gym.Env:
        return ScriptedTaskEnv(episode_length=2, reward_table=[[0.5, -1.0]], task_reward=1.0)

    reference = DummyVecEnv([lambda: TrialWrapper(make_env(), episodes_per_trial) for _ in range(3)])
    batched = VecTrialWrapper(DummyVecEnv([make_env for _ in range(3)]), episodes_per_trial)
    reference.seed(4)
    batched.seed(4)
    _assert_equal_obs(reference.reset(), batched.reset())
    queued: list[int | None] = [None, None, None]
    trials, step_of_trial, n_trials = 0, np.zeros(3, dtype=int), np.zeros(3, dtype=int)
    # sub-env 0 queues at its trials' first step, 1 at their last episode's first, 2 at every other trial's first
    when = [0, 2 * episodes_per_trial - 2, 0]
    drawn = 0
    for step in range(60):
        for i in range(3):
            skip = i == 2 and n_trials[i] % 2 == 1
            if queued[i] is None and not skip and step_of_trial[i] == when[i]:
                queued[i] = 1000 + 10 * step + i
                reference.env_method("set_next_task", queued[i], indices=[i])
                batched.set_next_task(i, queued[i])
        obs_r, rew_r, done_r, _ = reference.step(np.zeros(3, dtype=int))
        obs_b, rew_b, done_b, _ = batched.step(np.zeros(3, dtype=int))
        _assert_equal_obs(obs_r, obs_b)
        np.testing.assert_array_equal(rew_r, rew_b)
        np.testing.assert_array_equal(done_r, done_b)
        step_of_trial += 1
        for i in np.flatnonzero(done_r):
            if queued[i] is not None:
                assert obs_b[i][0] == queued[i] and batched.tasks[i] == queued[i]
                trials += 1
            else:
                assert obs_b[i][0] < 1000  # nothing queued: a drawn task
                drawn += 1
            queued[i], step_of_trial[i] = None, 0
            n_trials[i] += 1
    assert trials >= 10 and drawn >= 2
