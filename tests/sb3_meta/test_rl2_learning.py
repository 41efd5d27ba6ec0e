"""RL² learns to explore on a bandit where memory across episodes is needed (slow: minutes)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_meta import RL2, evaluate_meta_policy
from sb3_meta.common.envs.bandit import HiddenArmBanditEnv, best_memoryless_returns
from sb3_meta.rl2.evaluation import draw_held_out_tasks
from sb3_meta.rl2.policies import MlpLstmPolicy, process_sequence

N_ARMS, BEST_ARM_PROBABILITY = 4, 0.75
EPISODES_PER_TRIAL, EXPLORE_EPISODES = 8, 4
N_EVAL_TASKS = 512
HYPERPARAMETERS: dict[str, Any] = dict(
    n_envs=16,
    n_steps=64,
    batch_size=256,
    n_epochs=4,
    learning_rate=2e-3,
    gamma=0.9,
    gae_lambda=0.95,
    ent_coef=0.01,
    policy_kwargs=dict(lstm_hidden_size=64, net_arch=[64]),
)


class ResetAtInnerBoundariesPolicy(MlpLstmPolicy):
    """A broken RL²: the LSTM state is also reset where an inner episode starts (boundary flag, last input)."""

    @staticmethod
    def _process_sequence(  # type: ignore[override]
        features: th.Tensor, lstm_states: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor, lstm: th.nn.LSTM
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        return process_sequence(features, lstm_states, th.maximum(episode_starts, features[:, -1]), lstm)


def make_bandit() -> HiddenArmBanditEnv:
    return HiddenArmBanditEnv(n_arms=N_ARMS, best_arm_probability=BEST_ARM_PROBABILITY)


def train_and_evaluate(
    policy: str | type = "MlpLstmPolicy", total_timesteps: int = 250_000, seed: int = 0, **overrides: Any
) -> tuple[float, float, float]:
    """Train RL² on the bandit; return mean explore and exploit episode returns on held-out tasks, and seconds."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = RL2(
            policy,
            make_bandit,
            episodes_per_trial=EPISODES_PER_TRIAL,
            explore_episodes=EXPLORE_EPISODES,
            seed=seed,
            **{**HYPERPARAMETERS, **overrides},
        )
        start = time.perf_counter()
        model.learn(total_timesteps)
        seconds = time.perf_counter() - start
        report = evaluate_meta_policy(model, draw_held_out_tasks(make_bandit, N_EVAL_TASKS, seed=10_000))
    finally:
        th.set_num_threads(threads)
    assert report.explore_returns is not None and report.exploit_returns is not None
    return float(np.mean(report.explore_returns)), float(np.mean(report.exploit_returns)), seconds


@pytest.fixture(scope="module")
def memoryless() -> tuple[float, float]:
    return best_memoryless_returns(N_ARMS, BEST_ARM_PROBABILITY, EPISODES_PER_TRIAL, EXPLORE_EPISODES)


def learned_to_explore(explore: float, exploit: float, memoryless_exploit: float) -> bool:
    # 512 tasks x 4 exploit pulls: the standard error of the exploit mean is about 0.02.
    return exploit > explore + 0.15 and exploit > memoryless_exploit + 0.08


@pytest.mark.slow
def test_rl2_needs_and_uses_memory_across_episodes(memoryless: tuple[float, float]) -> None:
    explore, exploit, _ = train_and_evaluate()
    assert learned_to_explore(explore, exploit, memoryless[1]), (explore, exploit, memoryless)


@pytest.mark.slow
def test_resetting_the_state_at_inner_episodes_fails(memoryless: tuple[float, float]) -> None:
    explore, exploit, _ = train_and_evaluate(ResetAtInnerBoundariesPolicy)
    assert not learned_to_explore(explore, exploit, memoryless[1]), (explore, exploit, memoryless)
