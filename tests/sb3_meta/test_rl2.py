"""RL² and E-RL²: trial semantics in the learner, E-RL² masking, evaluation, save/load, determinism, errors."""

from __future__ import annotations

import csv
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_meta import ERL2, RL2, TrialWrapper, evaluate_meta_policy
from sb3_meta.common.envs.bandit import HiddenArmBanditEnv
from sb3_meta.common.envs.scripted import ScriptedTaskEnv
from sb3_meta.common.held_out import draw_held_out_tasks
from sb3_meta.common.wrappers import VecExploreRewardMask, VecTrialWrapper

TINY = dict(lstm_hidden_size=8, net_arch=[8])


def collect_one_rollout(model: RecurrentPPO) -> None:
    """Fill model.rollout_buffer once, without training."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs, None)
    assert model.env is not None
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)


def scripted(**kwargs: Any) -> Callable[[], ScriptedTaskEnv]:
    return lambda: ScriptedTaskEnv(**kwargs)


def test_trial_semantics_in_the_learner() -> None:
    # 3 inner episodes of 3 steps (the second one truncated): trials of 9 steps, two per sub-env and rollout.
    model = RL2(
        "MlpLstmPolicy",
        scripted(
            episode_length=3, reward_table=[[1, 0, 2], [0, 3, 1], [1, 1, 1]], truncated_episodes=(1,), n_actions=2
        ),
        episodes_per_trial=3,
        explore_episodes=1,
        n_envs=2,
        n_steps=18,
        # a critic LSTM of its own: the scripted task id (850) in the input saturates the shared one at init
        policy_kwargs=dict(TINY, enable_critic_lstm=True),
        seed=0,
    )
    collect_one_rollout(model)
    buffer = model.rollout_buffer
    trial_starts = np.zeros(18)
    trial_starts[[0, 9]] = 1
    for env in range(2):
        # Inner dones never reach the buffer: episode starts only where trials start.
        np.testing.assert_array_equal(buffer.episode_starts[:, env], trial_starts)
        # The boundary flag (last input) is set after every inner episode, the truncated one included.
        flags = np.zeros(18)
        flags[[3, 6, 12, 15]] = 1
        np.testing.assert_array_equal(buffer.observations[:, env, -1], flags)
        # The trial end is a termination: nothing bootstrapped into the rewards.
        np.testing.assert_array_equal(buffer.rewards[:, env], np.tile([1, 0, 2, 0, 3, 1, 1, 1, 1], 2))
    policy = model.policy
    features = th.as_tensor(buffer.observations[:, 0])
    zeros = (th.zeros(1, 1, 8), th.zeros(1, 1, 8))

    def values(observations: th.Tensor, starts: list[int]) -> np.ndarray:
        episode_starts = th.zeros(len(observations))
        episode_starts[starts] = 1.0
        with th.no_grad():
            out = policy.predict_values(observations, zeros, episode_starts)
        return out.flatten().numpy()

    for trial in (slice(0, 9), slice(9, 18)):
        # From a zero state at the trial start, carried through the whole trial: what the buffer recorded.
        np.testing.assert_allclose(buffer.values[trial, 0], values(features[trial], [0]), rtol=1e-5, atol=1e-6)
        reset_inside = values(features[trial], [0, 3, 6])
        assert not np.allclose(buffer.values[trial, 0][3:], reset_inside[3:], atol=1e-4), (
            "the hidden state is carried across inner episodes, not reset"
        )
    assert [info["l"] for info in model.ep_info_buffer] == [9, 9, 9, 9]
    assert [info["r"] for info in model.ep_info_buffer] == [10.0] * 4


@pytest.mark.parametrize("explore_episodes", [0, 2])
def test_erl2_masks_explore_rewards_for_the_gradient(explore_episodes: int) -> None:
    table = [[1.0, 2.0], [3.0, -1.0], [0.5, 4.0]]
    gamma = 0.9
    model = ERL2(
        "MlpLstmPolicy",
        scripted(episode_length=2, reward_table=table),
        episodes_per_trial=3,
        explore_episodes=explore_episodes,
        n_envs=2,
        n_steps=6,
        gamma=gamma,
        gae_lambda=1.0,
        policy_kwargs=TINY,
        seed=0,
    )
    # No value baseline: V = 0, so the advantages are the returns.
    with th.no_grad():
        model.policy.value_net.weight.zero_()
        model.policy.value_net.bias.zero_()
    collect_one_rollout(model)
    rewards = np.array(table).flatten()
    chi = (np.repeat(np.arange(3), 2) >= explore_episodes).astype(float)
    # R(x_i) = sum_{j >= i} gamma^(j - i) r_j chi_E(x_j)
    expected = np.array([sum(gamma ** (j - i) * rewards[j] * chi[j] for j in range(i, 6)) for i in range(6)])
    for env in range(2):
        np.testing.assert_allclose(model.rollout_buffer.returns[:, env], expected, rtol=1e-6)
        np.testing.assert_allclose(model.rollout_buffer.advantages[:, env], expected, rtol=1e-6)
        # The policy's input still carries the true previous rewards.
        np.testing.assert_array_equal(model.rollout_buffer.observations[1:, env, -2], rewards[:-1])
    assert [info["r"] for info in model.ep_info_buffer] == [pytest.approx(rewards.sum())] * 2
    sample = next(model.rollout_buffer.get(batch_size=None))
    used = sample.advantages.numpy()  # what the learner's minibatches carry (real steps only)
    np.testing.assert_allclose(np.sort(used), np.sort(np.tile(expected, 2)), rtol=1e-6)


def test_loaded_erl2_masks_as_the_saved_one(tmp_path: Any) -> None:
    make_env = scripted(episode_length=2, reward_table=[[1.0, 1.0]])
    model = ERL2(
        "MlpLstmPolicy",
        make_env,
        episodes_per_trial=3,
        explore_episodes=2,
        n_envs=2,
        n_steps=6,
        n_epochs=1,
        policy_kwargs=TINY,
    )
    model.save(tmp_path / "erl2")
    for loaded in (ERL2.load(tmp_path / "erl2", env=make_env), ERL2.load(tmp_path / "erl2")):
        if loaded.env is None:
            loaded.set_env(make_env)
        assert isinstance(loaded.env, VecExploreRewardMask) and loaded.env.explore_episodes == 2
        assert loaded.explore_episodes == 2 and loaded.episodes_per_trial == 3
        loaded.learn(12)
        np.testing.assert_array_equal(loaded.rollout_buffer.rewards[:, 0], [0, 0, 0, 0, 1, 1])


def test_fast_lstm_path_equals_the_per_step_loop() -> None:
    venv = make_vec_env(lambda: TrialWrapper(HiddenArmBanditEnv(pulls_per_episode=3), 3), n_envs=4, seed=0)
    kwargs: dict[str, Any] = dict(n_steps=40, batch_size=64, seed=0)
    kwargs["policy_kwargs"] = dict(lstm_hidden_size=16, enable_critic_lstm=True)  # sb3-contrib's default critic
    stock = RecurrentPPO("MlpLstmPolicy", venv, **kwargs)
    fast = RL2("MlpLstmPolicy", venv, episodes_per_trial=3, explore_episodes=1, **kwargs)
    fast.policy.load_state_dict(stock.policy.state_dict())
    collect_one_rollout(stock)  # sb3-contrib's buffer: padded minibatches
    n_batches = 0
    for batch in stock.rollout_buffer.get(batch_size=64):
        starts = batch.episode_starts.reshape(len(batch.lstm_states.pi[0][0]), -1)
        assert starts[:, 0].any() and not starts[:, 1:].any(), "buffer sequences start episodes at their first step"
        outputs = []
        for policy in (stock.policy, fast.policy):
            policy.zero_grad()
            values, log_prob, entropy = policy.evaluate_actions(
                batch.observations, batch.actions.long().flatten(), batch.lstm_states, batch.episode_starts
            )
            (values.sum() + log_prob.sum()).backward()
            grads = [p.grad.clone() for p in policy.parameters() if p.grad is not None]
            outputs.append((values, log_prob, entropy, grads))
        for stock_out, fast_out in zip(*outputs, strict=True):
            th.testing.assert_close(fast_out, stock_out, rtol=1e-6, atol=1e-7)
        n_batches += 1
    assert n_batches == 3
    # An episode start inside a sequence falls back to the loop, with the same result.
    lstm = fast.policy.lstm_actor
    features = th.randn(2 * 5, lstm.input_size)
    states = (th.randn(1, 2, 16), th.randn(1, 2, 16))
    starts = th.tensor([1.0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    out_stock, _ = stock.policy._process_sequence(features, states, starts, lstm)
    out_fast, _ = fast.policy._process_sequence(features, states, starts, lstm)
    th.testing.assert_close(out_fast, out_stock, rtol=0, atol=0)


def test_evaluation_returns_one_row_per_task_in_order() -> None:
    make_env = scripted(episode_length=2, reward_table=[[1.0, 0.0], [0.0, 2.0], [3.0, 0.0]], task_reward=0.5)
    model = RL2("MlpLstmPolicy", make_env, episodes_per_trial=3, explore_episodes=2, n_envs=2, policy_kwargs=TINY)
    tasks = [5, 1, 9]
    expected = np.array([[1.0, 2.0, 3.0]]) + np.array(tasks)[:, None] * 0.5 * 2
    report = evaluate_meta_policy(model, tasks)
    np.testing.assert_allclose(report.episode_returns, expected)
    np.testing.assert_allclose(report.explore_returns, expected[:, :2].mean(axis=1))
    np.testing.assert_allclose(report.exploit_returns, expected[:, 2])
    assert report.heuristics == {}
    two_envs = VecTrialWrapper(DummyVecEnv([make_env, make_env]), 3)
    chunked = evaluate_meta_policy(model, tasks, eval_env=two_envs, deterministic=True)
    np.testing.assert_allclose(chunked.episode_returns, expected)


def test_evaluation_callback_on_fixed_held_out_tasks(tmp_path: Any) -> None:
    model = RL2(
        "MlpLstmPolicy",
        HiddenArmBanditEnv,
        episodes_per_trial=4,
        explore_episodes=2,
        n_envs=2,
        n_steps=16,
        eval_freq=32,
        n_epochs=1,
        n_eval_tasks=6,
        policy_kwargs=TINY,
        seed=0,
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(96)
    assert [steps for steps, _ in model.eval_history] == [32, 64, 96]
    assert model.eval_tasks == draw_held_out_tasks(HiddenArmBanditEnv, 6, seed=model.eval_task_seed)
    for _, report in model.eval_history:
        assert report.episode_returns is not None and report.episode_returns.shape == (6, 4)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    logged = [float(row["eval/exploit_return"]) for row in rows if row["eval/exploit_return"]]
    np.testing.assert_allclose(logged, [np.mean(report.exploit_returns) for _, report in model.eval_history])
    assert "eval/gap" in rows[0] and "eval/explore_return" in rows[0]


def test_save_load_predictions_and_continued_training(tmp_path: Any) -> None:
    model = RL2(
        "MlpLstmPolicy",
        HiddenArmBanditEnv,
        episodes_per_trial=4,
        n_envs=2,
        n_steps=16,
        n_epochs=2,
        policy_kwargs=TINY,
        seed=2,
    )
    model.learn(64)
    model.save(tmp_path / "rl2")
    loaded = RL2.load(tmp_path / "rl2", env=HiddenArmBanditEnv)
    assert loaded.episodes_per_trial == 4 and loaded.env_spec is HiddenArmBanditEnv
    rng = np.random.default_rng(0)
    obs = rng.random((2, *model.observation_space.shape)).astype(np.float32)
    state = (rng.standard_normal((1, 2, 8)), rng.standard_normal((1, 2, 8)))
    starts = np.array([False, True])
    for m in (model, loaded):
        m.policy.set_training_mode(False)
    a1, s1 = model.predict(obs, state=state, episode_start=starts, deterministic=True)
    a2, s2 = loaded.predict(obs, state=state, episode_start=starts, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(s1[0], s2[0])
    np.testing.assert_array_equal(s1[1], s2[1])
    for p1, p2 in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(p1, p2)
    loaded.learn(32, reset_num_timesteps=False)
    assert loaded.num_timesteps == 96


@pytest.mark.parametrize("algo", [RL2, ERL2])
def test_determinism_under_a_seed(algo: type[RL2]) -> None:
    def train(seed: int) -> list[th.Tensor]:
        model = algo(
            "MlpLstmPolicy",
            HiddenArmBanditEnv,
            episodes_per_trial=4,
            explore_episodes=1,
            n_envs=2,
            n_steps=16,
            batch_size=16,
            n_epochs=2,
            policy_kwargs=TINY,
            seed=seed,
        )
        model.learn(64)
        return [p.detach().clone() for p in model.policy.parameters()]

    first, second, other = train(4), train(4), train(5)
    assert all(th.equal(a, b) for a, b in zip(first, second, strict=True))
    assert not all(th.equal(a, b) for a, b in zip(first, other, strict=True))


def test_krazy_world_integration(tmp_path: Any) -> None:
    pytest.importorskip("krazy_gym")
    model = ERL2(
        "MlpLstmPolicy", "KrazyWorld-v0", n_envs=3, n_steps=32, batch_size=48, n_epochs=1, policy_kwargs=TINY, seed=0
    )
    chain, venv = [], model.env
    while hasattr(venv, "venv"):
        chain.append(type(venv).__name__)
        venv = venv.venv
    assert chain == ["VecExploreRewardMask", "VecMonitor", "VecTrialWrapper"]
    assert type(venv).__name__ == "KrazyWorldVecEnv"
    model.learn(96)
    model.save(tmp_path / "erl2_krazy")
    loaded = ERL2.load(tmp_path / "erl2_krazy", env="KrazyWorld-v0")
    tasks = draw_held_out_tasks("KrazyWorld-v0", 3, seed=123)
    report = evaluate_meta_policy(loaded, tasks)
    assert report.episode_returns is not None and report.episode_returns.shape == (3, 5)
    assert set(report.heuristics) == {"tile_types_visited", "death_tile_deaths", "goals"}
    for values in report.heuristics.values():
        assert values.shape == (3,) and np.all(values >= 0)
    np.testing.assert_allclose(report.heuristics["goals"], report.episode_returns[:, 3:].mean(axis=1))


def test_image_and_dict_trial_observations() -> None:
    from tests.sb3_meta.test_trial_wrapper import DictScriptedEnv, ImageScriptedEnv

    cnn = RL2(
        "CnnLstmPolicy",
        ImageScriptedEnv,
        episodes_per_trial=2,
        explore_episodes=1,
        n_envs=2,
        n_steps=4,
        batch_size=8,
        n_epochs=1,
        policy_kwargs=dict(lstm_hidden_size=8, net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=8)),
        seed=0,
    )
    cnn.learn(8)
    assert set(cnn.observation_space.spaces) == {"observation", "prev_action", "prev_reward", "episode_boundary"}
    assert cnn.observation_space["observation"].shape == (3, 36, 36), "SB3 transposed the image inside the dict"
    multi = RL2(
        "MultiInputLstmPolicy",
        DictScriptedEnv,
        episodes_per_trial=2,
        explore_episodes=1,
        n_envs=2,
        n_steps=4,
        batch_size=8,
        n_epochs=1,
        policy_kwargs=TINY,
        seed=0,
    )
    multi.learn(8)
    with pytest.raises(ValueError, match="MultiInputLstmPolicy"):
        RL2("MlpLstmPolicy", DictScriptedEnv, episodes_per_trial=2, explore_episodes=1, n_envs=1)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="lower explore_episodes"):
        RL2("MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=3, explore_episodes=3)
    with pytest.raises(ValueError, match="episodes_per_trial must be >= 1"):
        ERL2("MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=0, explore_episodes=0)
    with pytest.raises(ValueError, match="use 'MlpLstmPolicy'"):
        RL2("MlpPolicy", HiddenArmBanditEnv)
    with pytest.raises(ValueError, match="TrialWrapper"):
        RL2("MlpLstmPolicy", DummyVecEnv([HiddenArmBanditEnv]))
    with pytest.raises(ValueError, match="pass episodes_per_trial=2"):
        RL2("MlpLstmPolicy", DummyVecEnv([lambda: TrialWrapper(HiddenArmBanditEnv(), 2)]), explore_episodes=1)
    with pytest.raises(TypeError, match="set_task"):
        RL2("MlpLstmPolicy", "CartPole-v1")


@pytest.mark.parametrize("cls", [RL2, ERL2])
def test_the_default_critic_has_memory(cls: type[RL2]) -> None:
    model = cls("MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=4, n_envs=2, policy_kwargs=TINY)
    assert model.policy.shared_lstm and model.policy.lstm_critic is None and model.policy.critic is None
    # the critic's value changes with what the trial has shown (the LSTM state), for the same observation
    obs = th.zeros(2, *model.observation_space.shape)
    states = (th.zeros(1, 2, 8), th.stack([th.zeros(1, 8), th.ones(1, 8)], dim=1))
    with th.no_grad():
        values = model.policy.predict_values(obs, states, th.zeros(2)).flatten()
    assert abs(float(values[0] - values[1])) > 1e-4
    own = cls("MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=4, policy_kwargs=dict(enable_critic_lstm=True))
    assert own.policy.lstm_critic is not None and not own.policy.shared_lstm
    memoryless = cls(
        "MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=4, policy_kwargs=dict(enable_critic_lstm=False)
    )
    assert memoryless.policy.critic is not None, "an explicit choice is kept"


def test_the_optimizer_is_fused_adam_unless_the_caller_chooses() -> None:
    def group(**kwargs: Any) -> dict[str, Any]:
        model = RL2("MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=4, n_envs=2, eval_freq=0, **kwargs)
        return model.policy.optimizer.param_groups[0]

    default = group(policy_kwargs=TINY)
    assert default["fused"] and default["eps"] == 1e-5  # SB3's Adam settings, in one kernel
    assert not group(policy_kwargs=dict(TINY, optimizer_kwargs=dict(eps=1e-8)))["fused"]  # the caller's kwargs
    sgd = group(policy_kwargs=dict(TINY, optimizer_class=th.optim.SGD))
    assert "momentum" in sgd and not sgd.get("fused")
    old_path = type("OldPath", (RL2,), {"_fast_paths": False})  # the benchmark's old path: SB3's Adam
    model = old_path(
        "MlpLstmPolicy", HiddenArmBanditEnv, episodes_per_trial=4, n_envs=2, eval_freq=0, policy_kwargs=TINY
    )
    assert not model.policy.optimizer.param_groups[0]["fused"]
