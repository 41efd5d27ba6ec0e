"""RL² learns a memory task with four inner episodes under both ``set_task`` timings (slow: about a minute each).

Two doors, one of which (the task) pays 1 when chosen at an episode's first step; the episode's second step
pays nothing and erases the previous action and reward from the input, so the door found in episode 1 must
be carried in the LSTM's state. Optimal per-episode returns: [0.5, 1, 1, 1]. When the trial machinery changed
an immediate-apply env's task inside the last inner episode, RL² stayed near 0.5 there.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_meta import RL2, evaluate_meta_policy

EPISODES = 4


class TwoDoorEnv(gym.Env):
    """Two doors; the task is the paying one. ``immediate``: ``set_task`` changes the running episode's door
    (ProMP's, garage's convention); else it takes effect at the next reset (krazy_gym's)."""

    def __init__(self, immediate: bool) -> None:
        self.immediate = immediate
        self.observation_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.door: int | None = None
        self._next_door: int | None = None
        self._step = 0

    def sample_tasks(self, n: int) -> list[int]:
        return [int(door) for door in self.np_random.integers(2, size=n)]

    def set_task(self, task: int) -> None:
        self._next_door = int(task)
        if self.immediate:
            self.door = int(task)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self._next_door is None:
            self._next_door = self.sample_tasks(1)[0]
        self.door, self._step = self._next_door, 0
        return self._observe(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(self._step == 0 and int(action) == self.door)
        self._step += 1
        return self._observe(), reward, self._step == 2, False, {}

    def _observe(self) -> np.ndarray:
        return np.eye(2, dtype=np.float32)[min(self._step, 1)]


def train_and_evaluate(immediate: bool, seed: int, timesteps: int) -> np.ndarray:
    model = RL2(
        "MlpLstmPolicy",
        lambda: TwoDoorEnv(immediate),
        episodes_per_trial=EPISODES,
        explore_episodes=1,
        n_envs=8,
        n_steps=64,
        batch_size=512,
        n_epochs=4,
        learning_rate=3e-3,
        ent_coef=0.01,
        policy_kwargs=dict(lstm_hidden_size=16, net_arch=[16]),
        eval_freq=0,
        n_eval_tasks=256,
        seed=seed,
    )
    model.learn(timesteps)
    report = evaluate_meta_policy(model, model.held_out_tasks(), deterministic=True)
    assert report.episode_returns is not None
    return report.episode_returns.mean(axis=0)


@pytest.mark.slow
@pytest.mark.parametrize("immediate", [True, False], ids=["immediate", "deferred"])
def test_rl2_reaches_the_optimum_in_later_episodes_under_both_set_task_timings(immediate: bool) -> None:
    returns = train_and_evaluate(immediate, seed=0, timesteps=40_000)
    print(f"per-episode returns ({'immediate' if immediate else 'deferred'} set_task): {np.round(returns, 3)}")
    assert np.all(returns[1:] >= 0.95), returns
