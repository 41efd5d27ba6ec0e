"""A multi-armed bandit with a hidden best arm per task, where RL² needs memory across episodes."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

BANDIT_ID = "HiddenArmBandit-v0"


class HiddenArmBanditEnv(gym.Env):
    """Bernoulli bandit whose best arm is the task, one pull per episode by default (as in RL²'s bandits).

    A task is the index of the best arm, which pays 1 with probability ``best_arm_probability``; every other
    arm pays 1 with probability ``other_arm_probability`` (default 0, so that one success identifies the
    task). The observation is a constant; all that identifies the task is the history of pulls and rewards.
    Inside an RL² trial the previous action and reward are part of the input, which gives one step of memory:
    with Bernoulli rewards that is not enough (after a failure on the best arm a memoryless policy cannot
    tell whether that arm ever paid), so a policy must carry its memory across episodes to exploit.
    :func:`best_memoryless_returns` computes what the best such one-step policy gets.

    Task protocol: ``sample_tasks(n)`` draws best arms uniformly from the env's RNG (seeded by
    ``reset(seed=...)``); ``set_task(task)`` fixes the task of every following reset (``None`` unfixes);
    ``reset(options={"task": task})`` does the same; an unfixed reset draws a new task.

    :param n_arms: number of arms
    :param best_arm_probability: probability that the best arm pays 1
    :param other_arm_probability: probability that any other arm pays 1
    :param pulls_per_episode: pulls per episode (the episode terminates after them)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        n_arms: int = 4,
        best_arm_probability: float = 0.75,
        other_arm_probability: float = 0.0,
        pulls_per_episode: int = 1,
    ) -> None:
        if n_arms < 2:
            raise ValueError(f"n_arms must be >= 2, got {n_arms}")
        if not 0.0 <= other_arm_probability < best_arm_probability <= 1.0:
            raise ValueError("need 0 <= other_arm_probability < best_arm_probability <= 1")
        if pulls_per_episode < 1:
            raise ValueError(f"pulls_per_episode must be >= 1, got {pulls_per_episode}")
        self.n_arms = n_arms
        self.best_arm_probability = best_arm_probability
        self.other_arm_probability = other_arm_probability
        self.pulls_per_episode = pulls_per_episode
        self.observation_space = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
        self.action_space = spaces.Discrete(n_arms)
        self._fixed_task: int | None = None
        self._task = 0
        self._pulls = 0

    def sample_tasks(self, n: int) -> list[int]:
        return [int(arm) for arm in self.np_random.integers(self.n_arms, size=n)]

    def set_task(self, task: int | None) -> None:
        if task is not None and not 0 <= int(task) < self.n_arms:
            raise ValueError(f"A task is a best-arm index in [0, {self.n_arms}), got {task!r}")
        self._fixed_task = None if task is None else int(task)

    def get_task(self) -> int:
        return self._task if self._fixed_task is None else self._fixed_task

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options and "task" in options:
            self.set_task(options["task"])
        self._task = self._fixed_task if self._fixed_task is not None else self.sample_tasks(1)[0]
        self._pulls = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        probability = self.best_arm_probability if int(action) == self._task else self.other_arm_probability
        reward = float(self.np_random.random() < probability)
        self._pulls += 1
        return np.zeros(1, dtype=np.float32), reward, self._pulls >= self.pulls_per_episode, False, {}


def best_memoryless_returns(
    n_arms: int = 4,
    best_arm_probability: float = 0.75,
    episodes_per_trial: int = 8,
    explore_episodes: int = 4,
    restarts: int = 8,
    iterations: int = 300,
) -> tuple[float, float]:
    """Explore and exploit episode returns of the best one-step-memory policy found, computed exactly.

    The policy sees what a trial input carries after an LSTM reset: the previous action (or none, at the
    trial's start) and the previous reward, and nothing older. For one-pull episodes (other arms never
    paying) the distribution over (task, input) is propagated exactly through the trial and the mean
    exploit-episode return is maximised over tabular stochastic policies by gradient ascent from several
    random starts. Memoryless policies are not guaranteed to be found at their global optimum this way;
    the figure is what a careful search reaches.

    :return: (mean explore-episode return, mean exploit-episode return) of the best policy found
    """
    import torch as th

    n_inputs = (n_arms + 1) * 2  # previous action (n_arms = none) x previous reward
    start = n_arms * 2
    best = (0.0, -1.0)
    for restart in range(restarts):
        generator = th.Generator().manual_seed(restart)
        logits = th.randn(n_inputs, n_arms, generator=generator, requires_grad=True)
        optimizer = th.optim.Adam([logits], lr=0.1)
        for _ in range(iterations):
            policy = th.softmax(logits, dim=-1)
            joint = th.zeros(n_arms, n_inputs)  # P(task, input)
            joint[:, start] = 1.0 / n_arms
            expected = []
            for _ in range(episodes_per_trial):
                pulls = joint @ policy  # P(task, arm)
                success = best_arm_probability * th.diagonal(pulls)  # P(task, pulled arm = task, paid)
                expected.append(success.sum())
                arms = th.arange(n_arms)
                joint = th.zeros(n_arms, n_inputs)
                joint[:, arms * 2] = pulls
                joint[arms, arms * 2] -= success
                joint[arms, arms * 2 + 1] = success
            returns = th.stack(expected)
            objective = returns[explore_episodes:].mean()
            optimizer.zero_grad()
            (-objective).backward()
            optimizer.step()
        explore = returns[:explore_episodes].mean().item() if explore_episodes else float("nan")
        if objective.item() > best[1]:
            best = (explore, objective.item())
    return best


if BANDIT_ID not in gym.registry:
    gym.register(BANDIT_ID, entry_point="sb3_meta.common.envs.bandit:HiddenArmBanditEnv")
