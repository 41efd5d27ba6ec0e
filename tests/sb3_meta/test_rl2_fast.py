"""RL²'s fast paths against sb3-contrib's: the padding-free training pass, the fused collection step, memory
carried across rollout boundaries."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_meta import RL2, TrialWrapper
from sb3_meta.common.envs.bandit import HiddenArmBanditEnv
from sb3_meta.rl2 import native_lstm
from sb3_meta.rl2.buffers import PackedRecurrentRolloutBuffer, sequence_layout
from sb3_meta.rl2.policies import MlpLstmPolicy, run_layers

CRITICS = {
    "own LSTM": dict(enable_critic_lstm=True),
    "shared LSTM": dict(shared_lstm=True, enable_critic_lstm=False),
    "no memory": dict(enable_critic_lstm=False),
}
# torch.lstm_cell (fused step) and nn.LSTM's oneDNN kernel (sb3-contrib) round differently in the last bit
EXACT = ("observations", "actions", "rewards", "episode_starts")
CLOSE = ("values", "log_probs", "returns", "advantages")
STATES = ("hidden_states_pi", "cell_states_pi", "hidden_states_vf", "cell_states_vf")


def bandit_trials(n_envs: int = 4) -> Any:
    # trials of 3 episodes x 3 pulls = 9 steps
    return make_vec_env(lambda: TrialWrapper(HiddenArmBanditEnv(pulls_per_episode=3), 3), n_envs=n_envs, seed=0)


def stock_and_fast(critic: dict[str, Any], **kwargs: Any) -> tuple[RecurrentPPO, RL2]:
    """sb3-contrib's RecurrentPPO and RL2 with the same weights on identical envs."""
    # RecurrentPPO's defaults where RL2's differ
    stock_defaults = dict(learning_rate=3e-4, n_epochs=10, gae_lambda=0.95, ent_coef=0.0, max_grad_norm=0.5)
    kwargs = dict(stock_defaults, n_steps=40, batch_size=64, seed=0, **kwargs)
    kwargs["policy_kwargs"] = dict(lstm_hidden_size=16, **critic)
    stock = RecurrentPPO("MlpLstmPolicy", bandit_trials(), **kwargs)
    fast = RL2("MlpLstmPolicy", bandit_trials(), episodes_per_trial=3, explore_episodes=1, eval_freq=0, **kwargs)
    fast.policy.load_state_dict(stock.policy.state_dict())
    return stock, fast


def collect(model: RecurrentPPO, rollouts: int = 1, torch_seed: int = 7) -> None:
    _, callback = model._setup_learn(model.n_steps * model.n_envs * rollouts, None)
    model.set_logger(configure(None, [""]))
    th.manual_seed(torch_seed)
    assert model.env is not None
    for _ in range(rollouts):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)


def same_rollout(stock: RecurrentPPO, fast: RL2) -> None:
    """Collect one rollout with sb3-contrib's code and give RL2's buffer the same data."""
    collect(stock)
    collect(fast)
    for name in EXACT + CLOSE + STATES:
        setattr(fast.rollout_buffer, name, getattr(stock.rollout_buffer, name).copy())


@pytest.mark.parametrize("critic", CRITICS.values(), ids=CRITICS.keys())
def test_fused_collection_fills_the_buffer_as_sb3_contrib(critic: dict[str, Any]) -> None:
    stock, fast = stock_and_fast(critic)
    assert isinstance(fast.rollout_buffer, PackedRecurrentRolloutBuffer)
    collect(stock, rollouts=2)
    collect(fast, rollouts=2)
    for name in EXACT:  # the same random draws give the same actions, hence the same trials
        np.testing.assert_array_equal(getattr(fast.rollout_buffer, name), getattr(stock.rollout_buffer, name), name)
    for name in CLOSE + STATES:
        got, want = getattr(fast.rollout_buffer, name), getattr(stock.rollout_buffer, name)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6, err_msg=name)
    assert np.abs(stock.rollout_buffer.hidden_states_vf).max() > 0.01
    # the trial statistics SB3 logs (read from the done sub-envs' infos only)
    assert len(stock.ep_info_buffer) > 0
    episodes = [[(e["r"], e["l"]) for e in model.ep_info_buffer] for model in (fast, stock)]
    assert episodes[0] == episodes[1]
    for got_states, want_states in zip(fast._last_lstm_states, stock._last_lstm_states, strict=True):  # type: ignore[arg-type]
        for got, want in zip(got_states, want_states, strict=True):
            th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_fused_step_samples_gaussian_actions_as_sb3() -> None:
    box = spaces.Box(-1.0, 1.0, (5,), np.float32)
    policy = MlpLstmPolicy(box, spaces.Box(-2.0, 2.0, (3,), np.float32), lambda _: 1e-3, lstm_hidden_size=8)
    with th.no_grad():
        policy.log_std.copy_(th.tensor([-0.5, 0.0, 0.7]))
    assert policy.supports_fused_collection()
    obs = th.rand(6, 5) * 2 - 1
    states = RNNStates(*[(th.randn(1, 6, 8), th.randn(1, 6, 8)) for _ in range(2)])
    starts = th.tensor([1.0, 0, 0, 1, 0, 0])
    th.manual_seed(3)
    fused = policy.collect_step(obs, states, starts)
    th.manual_seed(3)
    with th.no_grad():
        stock = policy.forward(obs, states, starts)
    assert not th.equal(fused[0], policy.action_net(policy.mlp_extractor.forward_actor(fused[3].pi[0][0])))
    for got, want in zip(fused[:3], stock[:3], strict=True):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    for got_state, want_state in zip(fused[3], stock[3], strict=True):
        th.testing.assert_close(got_state[0], want_state[0], rtol=1e-5, atol=1e-6)
        th.testing.assert_close(got_state[1], want_state[1], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kernel", ["oneDNN", "compiled"])
@pytest.mark.parametrize("critic", CRITICS.values(), ids=CRITICS.keys())
def test_packed_pass_equals_sb3_contrib_padded_pass(
    critic: dict[str, Any], kernel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(native_lstm.KERNEL, "enabled", kernel == "compiled")
    assert native_lstm.available() == (kernel == "compiled")
    stock, fast = stock_and_fast(critic)
    same_rollout(stock, fast)
    np.random.seed(11)  # noqa: NPY002  (sb3-contrib's buffer draws from np.random)
    stock_batches = list(stock.rollout_buffer.get(batch_size=64))
    np.random.seed(11)  # noqa: NPY002  (sb3-contrib's buffer draws from np.random)
    fast_batches = list(fast.rollout_buffer.get(batch_size=64))
    assert len(fast_batches) == len(stock_batches) == 3
    for padded, packed in zip(stock_batches, fast_batches, strict=True):
        mask = padded.mask > 0
        np.testing.assert_array_equal(packed.advantages.numpy(), padded.advantages[mask].numpy())
        np.testing.assert_array_equal(packed.old_log_prob.numpy(), padded.old_log_prob[mask].numpy())
        actions = padded.actions.long().flatten()

        def stock_pass(p: Any = padded, a: th.Tensor = actions, m: th.Tensor = mask) -> list[th.Tensor]:
            out = stock.policy.evaluate_actions(p.observations, a, p.lstm_states, p.episode_starts)
            return [x.flatten()[m] for x in out]

        def fast_pass(p: Any = packed) -> list[th.Tensor]:
            out = fast.policy.evaluate_actions_packed(
                p.observations, p.actions.long().flatten(), p.lstm_states, p.layout
            )
            return [x.flatten() for x in out if x is not None]

        with th.no_grad():  # oneDNN without autograd: the same floats; the compiled LSTM rounds differently
            for got, want in zip(fast_pass(), stock_pass(), strict=True):
                tolerance = 0.0 if kernel == "oneDNN" else 1e-6
                th.testing.assert_close(got, want, rtol=tolerance, atol=tolerance)
        grads = []
        for policy, run in ((stock.policy, stock_pass), (fast.policy, fast_pass)):
            policy.zero_grad()
            values, log_prob, entropy = run()
            # with autograd, oneDNN's LSTM training kernel rounds segments and single steps differently
            outputs = (values, log_prob, entropy)
            weights = th.linspace(-1, 1, len(log_prob))
            (values.square().mean() + (log_prob * weights).mean() + entropy.mean()).backward()
            grads.append(([p.grad.clone() for p in policy.parameters() if p.grad is not None], outputs))
        (stock_grads, stock_out), (fast_grads, fast_out) = grads
        for got, want in zip(fast_out, stock_out, strict=True):
            th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7 if kernel == "oneDNN" else 1e-6)
        assert len(fast_grads) == len(stock_grads) > 0
        for got, want in zip(fast_grads, stock_grads, strict=True):
            th.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("clip_range_vf", [None, 0.1])
def test_training_update_equals_sb3_contrib(clip_range_vf: float | None) -> None:
    # SGD: the parameters after the update follow the gradients linearly (Adam's sign-like first step would
    # turn float-level differences of near-zero gradients into full steps).
    critic = dict(enable_critic_lstm=True, optimizer_class=th.optim.SGD)
    stock, fast = stock_and_fast(critic, n_epochs=2, learning_rate=0.05, clip_range_vf=clip_range_vf, ent_coef=0.01)
    same_rollout(stock, fast)
    logged = []
    for model in (stock, fast):
        model.set_logger(configure(None, [""]))
        np.random.seed(5)  # noqa: NPY002
        model.train()
        logged.append(dict(model.logger.name_to_value))
    moved = 0.0
    initial = RecurrentPPO("MlpLstmPolicy", bandit_trials(), seed=0, policy_kwargs=stock.policy_kwargs).policy
    after = zip(fast.policy.state_dict().items(), stock.policy.state_dict().values(), strict=True)
    for ((name, got), want), before in zip(after, initial.state_dict().values(), strict=True):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6, msg=name)
        moved = max(moved, float((want - before).abs().max()))
    assert moved > 1e-3, "the update changed the parameters"
    for key in (
        "train/policy_gradient_loss",
        "train/value_loss",
        "train/entropy_loss",
        "train/approx_kl",
        "train/loss",
    ):
        assert logged[1][key] == pytest.approx(logged[0][key], rel=1e-5, abs=1e-7), key
    assert logged[1]["train/clip_fraction"] == logged[0]["train/clip_fraction"]


def test_memory_is_carried_across_rollout_boundaries() -> None:
    # Trials of 9 steps, rollouts of 4 steps per env: every trial spans several rollouts. The rule: a sequence
    # cut at a rollout (or minibatch) boundary starts from the LSTM state recorded during collection, so the
    # training pass recomputes exactly what the policy computed while acting.
    kwargs: dict[str, Any] = dict(n_steps=4, batch_size=8, seed=0, policy_kwargs=dict(lstm_hidden_size=16))
    model = RL2("MlpLstmPolicy", bandit_trials(), episodes_per_trial=3, explore_episodes=1, eval_freq=0, **kwargs)
    collect(model, rollouts=2)  # steps 4..7 of each env's first trial
    buffer = model.rollout_buffer
    assert not buffer.episode_starts.any(), "no trial starts inside this rollout"
    assert np.abs(buffer.hidden_states_pi[0]).min() > 0, "the state at the rollout start is the trial's, not zero"
    for zero_cut_states in (False, True):
        values, log_probs, indices = [], [], []
        for batch in buffer.get(batch_size=8):
            states = batch.lstm_states
            if zero_cut_states:
                states = RNNStates(*[(th.zeros_like(h), th.zeros_like(c)) for h, c in states])
            with th.no_grad():
                v, lp, _ = model.policy.evaluate_actions_packed(
                    batch.observations, batch.actions.long().flatten(), states, batch.layout
                )
            values.append(v.flatten())
            log_probs.append(lp)
            indices.append(batch.indices)
        order = np.argsort(np.concatenate(indices))
        recomputed = th.cat(values)[order].numpy()
        if zero_cut_states:
            assert not np.allclose(recomputed, buffer.values.flatten(), atol=1e-4), "the control loses the memory"
        else:
            np.testing.assert_allclose(recomputed, buffer.values.flatten(), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(
                th.cat(log_probs)[order].numpy(), buffer.log_probs.flatten(), rtol=1e-5, atol=1e-6
            )


def test_sequence_layout_places_every_row_once() -> None:
    seq_starts = np.array([0, 3, 4, 10, 12])
    layout, order = sequence_layout(seq_starts, 20, alive_fraction=0.6)
    lengths = np.diff(np.append(seq_starts, 20))
    np.testing.assert_array_equal(lengths[order], [8, 6, 3, 2, 1])
    assert layout.segments[0][2] == 5 and layout.segments[-1][1] == 8
    grid = layout.pad_index.view(8, 5)
    positions = []
    for t0, t1, alive in layout.segments:
        positions.append(grid[t0:t1, :alive].reshape(-1))
    placed = th.cat(positions)[layout.out_index]
    np.testing.assert_array_equal(placed.numpy(), np.arange(20))


def test_a_changed_process_sequence_keeps_sb3_contribs_paths() -> None:
    from tests.sb3_meta.rl2_bandit import ResetAtInnerBoundariesPolicy

    model = RL2(ResetAtInnerBoundariesPolicy, bandit_trials(), episodes_per_trial=3, explore_episodes=1, eval_freq=0)
    assert type(model.rollout_buffer) is not PackedRecurrentRolloutBuffer
    assert not model.policy.supports_fused_collection()
    assert RL2(
        "MlpLstmPolicy", bandit_trials(), episodes_per_trial=3, explore_episodes=1
    ).policy.supports_fused_collection()


@pytest.mark.parametrize("kernel", ["torch", "compiled"])
def test_heads_without_module_calls_compute_the_modules(kernel: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(native_lstm.KERNEL, "enabled", kernel == "compiled")
    th.manual_seed(0)
    layers = th.nn.Sequential(
        th.nn.Linear(8, 16), th.nn.Tanh(), th.nn.Linear(16, 16), th.nn.ReLU(), th.nn.LayerNorm(16), th.nn.Linear(16, 3)
    )
    x = th.randn(64, 8)
    if kernel == "torch":  # torch's own functions: the same floats
        assert th.equal(run_layers(layers, x), layers(x))
    else:  # the compiled tanh: within a few float ulps
        th.testing.assert_close(run_layers(layers, x), layers(x), rtol=1e-6, atol=1e-6)
    assert th.equal(run_layers(layers[0], x), layers[0](x))
    assert not th.equal(run_layers(layers[:-1], x)[:, :3], layers(x))  # the comparison sees a missing layer


def test_fused_step_without_episode_starts_is_the_step_with_none_starting() -> None:
    model = RL2("MlpLstmPolicy", bandit_trials(6), episodes_per_trial=3, explore_episodes=1, eval_freq=0, seed=0)
    policy = model.policy
    obs = th.rand(6, *model.observation_space.shape)
    states = RNNStates(*[(th.randn(1, 6, 256), th.randn(1, 6, 256)) for _ in range(2)])
    outputs = []
    for starts in (None, th.zeros(6), th.tensor([0.0, 1, 0, 0, 0, 0])):
        th.manual_seed(5)
        outputs.append(policy.collect_step(obs, states, starts))
    for got, want in zip(outputs[0][:3], outputs[1][:3], strict=True):
        assert th.equal(got, want)
    assert th.equal(outputs[0][3].pi[0], outputs[1][3].pi[0]) and th.equal(outputs[0][3].vf[1], outputs[1][3].vf[1])
    assert not th.equal(outputs[0][3].pi[0][:, 1], outputs[2][3].pi[0][:, 1])  # a start does reset


ACTION_SPACES = {
    "discrete": spaces.Discrete(4),
    "box": spaces.Box(-0.5, 0.5, (3,), np.float32),
}


@pytest.mark.parametrize("critic", ["own LSTM", "shared LSTM"])  # the shared LSTM's step is the compiled one
@pytest.mark.parametrize("deterministic", [False, True], ids=["sampled", "deterministic"])
@pytest.mark.parametrize("action_space", ACTION_SPACES.values(), ids=ACTION_SPACES.keys())
def test_act_step_takes_predicts_actions(action_space: spaces.Space, deterministic: bool, critic: str) -> None:
    # Eight steps of 6 envs with episode starts, states kept as tensors against predict's numpy round trip.
    box = spaces.Box(-1.0, 1.0, (5,), np.float32)
    policy = MlpLstmPolicy(box, action_space, lambda _: 1e-3, lstm_hidden_size=8, **CRITICS[critic])
    assert (policy._step_plan(th.zeros(6, 5), (th.zeros(1, 6, 8), th.zeros(1, 6, 8))) is not None) == (
        critic == "shared LSTM"
    )
    if isinstance(action_space, spaces.Box):
        with th.no_grad():
            policy.log_std.copy_(th.tensor([-0.5, 0.0, 0.7]))  # wide enough that clipping matters
    rng = np.random.default_rng(0)
    states = (th.zeros(1, 6, 8), th.zeros(1, 6, 8))
    stock_state = None
    for step in range(8):
        obs = rng.uniform(-1, 1, (6, 5)).astype(np.float32)
        starts = np.ones(6, dtype=bool) if step == 0 else rng.random(6) < 0.3
        th.manual_seed(step)
        stock_actions, stock_state = policy.predict(obs, stock_state, starts, deterministic)
        th.manual_seed(step)
        start_flags = th.as_tensor(starts, dtype=th.float32)
        actions, states = policy.act_step(th.as_tensor(obs), states, start_flags, deterministic)
        got = actions.numpy()
        if isinstance(action_space, spaces.Box):
            assert (np.abs(got) > 0.5).any() or deterministic  # predict clips; the caller of act_step does
            got = np.clip(got, action_space.low, action_space.high)
            np.testing.assert_allclose(got, stock_actions, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(got, stock_actions)
        for mine, theirs in zip(states, stock_state, strict=True):
            np.testing.assert_allclose(mine.numpy(), theirs, rtol=1e-5, atol=1e-6)
