"""RL²'s compiled LSTM (sb3_meta/rl2/packed_lstm.cpp) against nn.LSTM (oneDNN), its fallback, its tanh, and the
compiled collection step against the torch step."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.type_aliases import RNNStates

from sb3_meta import RL2
from sb3_meta.common import native
from sb3_meta.common.native import Kernel
from sb3_meta.rl2 import evaluation, native_lstm
from sb3_meta.rl2.buffers import sequence_layout
from sb3_meta.rl2.policies import MlpLstmPolicy, lstm_over_layout
from tests.sb3_meta.test_rl2_fast import bandit_trials


def sequences(n_rows: int, n_seq: int, seed: int) -> np.ndarray:
    """Starts of ``n_seq`` sequences of random lengths (some of one step) over ``n_rows`` rows."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(1, n_rows), n_seq - 1, replace=False))
    return np.concatenate(([0], cuts))


def inputs(n_rows: int, in_dim: int, dense: bool, seed: int) -> th.Tensor:
    generator = th.Generator().manual_seed(seed)
    if dense:
        return th.randn(n_rows, in_dim, generator=generator)
    x = th.zeros(n_rows, in_dim)  # one-hot blocks and a real-valued column, as a trial observation
    x.scatter_(1, th.randint(0, in_dim - 1, (n_rows, 5), generator=generator), 1.0)
    x[:, -1] = th.randn(n_rows, generator=generator)
    return x


def outputs_and_gradients(
    lstm: th.nn.LSTM, x: th.Tensor, states: tuple[th.Tensor, th.Tensor], starts: np.ndarray, compiled: bool
) -> tuple[th.Tensor, list[th.Tensor]]:
    layout, _ = sequence_layout(starts, len(x))
    native_lstm.KERNEL.enabled = compiled
    try:
        lstm.zero_grad()
        out = lstm_over_layout(x, states, layout, lstm)
        weights = th.linspace(-1.0, 2.0, out.numel()).view_as(out)
        (out * weights).sum().backward()
    finally:
        native_lstm.KERNEL.enabled = True
    return out.detach(), [p.grad.clone() for p in lstm.parameters() if p.grad is not None]


def test_the_compiled_lstm_is_built_here() -> None:
    # CI runs on a machine with a C++ compiler: the kernel must build there, or the tests below test nothing
    assert native_lstm.available(), native_lstm.KERNEL.error


@pytest.mark.parametrize("dense", [False, True], ids=["sparse input", "dense input"])
@pytest.mark.parametrize("bias", [True, False], ids=["bias", "no bias"])
def test_compiled_lstm_computes_what_nn_lstm_computes(dense: bool, bias: bool) -> None:
    th.manual_seed(0)
    n_rows, in_dim, hidden = 300, 23, 16
    lstm = th.nn.LSTM(in_dim, hidden, bias=bias)
    x = inputs(n_rows, in_dim, dense, seed=1)
    starts = sequences(n_rows, 25, seed=2)
    n_seq = len(starts)
    states = (0.5 * th.randn(1, n_seq, hidden), 0.5 * th.randn(1, n_seq, hidden))
    assert native_lstm.applies(lstm, x, states)
    want, want_grads = outputs_and_gradients(lstm, x, states, starts, compiled=False)
    got, got_grads = outputs_and_gradients(lstm, x, states, starts, compiled=True)
    th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert len(got_grads) == len(want_grads) == (4 if bias else 2)
    for got_grad, want_grad in zip(got_grads, want_grads, strict=True):
        th.testing.assert_close(got_grad, want_grad, rtol=1e-5, atol=1e-5 * float(want_grad.abs().max()))
    # the initial states matter: the same pass from zero states differs
    zero = (th.zeros_like(states[0]), th.zeros_like(states[1]))
    assert not th.allclose(outputs_and_gradients(lstm, x, zero, starts, compiled=True)[0], want, atol=1e-3)


def test_compiled_step_computes_what_lstm_cell_computes_and_sees_weight_updates() -> None:
    th.manual_seed(0)
    lstm = th.nn.LSTM(30, 8)
    x = inputs(12, 30, dense=False, seed=5)
    states = (th.randn(1, 12, 8), th.randn(1, 12, 8))
    optimizer = th.optim.SGD(lstm.parameters(), lr=0.5)
    for update in range(3):
        native_lstm.KERNEL.enabled = True
        assert native_lstm.applies(lstm, x, states)
        with th.no_grad():
            got_h, got_c = native_lstm.lstm_step(lstm, x, states)
            weights = [lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0]
            want_h, want_c = th.lstm_cell(x, (states[0][0], states[1][0]), *weights)
        th.testing.assert_close(got_h, want_h, rtol=1e-5, atol=1e-6)
        th.testing.assert_close(got_c, want_c, rtol=1e-5, atol=1e-6)
        if update == 0:  # an optimizer step changes the weights in place: the next step must see it
            lstm(x.unsqueeze(0))[0].square().sum().backward()
            optimizer.step()
        else:  # so does load_state_dict
            lstm.load_state_dict({name: 2 * value for name, value in lstm.state_dict().items()})


def test_compiled_lstm_saturates_without_overflow() -> None:
    th.manual_seed(0)
    lstm = th.nn.LSTM(4, 8)
    with th.no_grad():
        for parameter in lstm.parameters():
            parameter.mul_(200.0)  # pre-activations of hundreds: exp would overflow without its clamp
    x = inputs(40, 4, dense=True, seed=3)
    starts = sequences(40, 4, seed=4)
    states = (th.zeros(1, 4, 8), th.zeros(1, 4, 8))
    want, _ = outputs_and_gradients(lstm, x, states, starts, compiled=False)
    got, grads = outputs_and_gradients(lstm, x, states, starts, compiled=True)
    th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert all(bool(th.isfinite(grad).all()) for grad in grads)


def test_compiled_tanh_is_within_five_ulps_and_has_torchs_gradient() -> None:
    assert native_lstm.available(), native_lstm.KERNEL.error
    x = th.cat((th.linspace(-12.0, 12.0, 200_001), th.logspace(-9, 0, 20_001), -th.logspace(-9, 0, 20_001)))
    exact = th.tanh(x.double())
    ulp = (th.nextafter(exact.float().abs(), th.tensor(float("inf"))) - exact.float().abs()).double()
    got = native_lstm.tanh(x)
    assert float(((got.double() - exact).abs() / ulp).max()) <= 5.0
    assert not th.equal(got, th.tanh(x))  # the kernel's, not torch's, was measured
    leaf = th.randn(33, 7, requires_grad=True)
    weights = th.randn(33, 7)
    (native_lstm.tanh(leaf) * weights).sum().backward()
    assert leaf.grad is not None
    th.testing.assert_close(leaf.grad, weights * (1 - native_lstm.tanh(leaf.detach()) ** 2), rtol=1e-6, atol=1e-7)
    assert native_lstm.tanh(x.double()).dtype == th.float64  # other dtypes keep torch's tanh
    assert th.equal(native_lstm.tanh(x.double()), th.tanh(x.double()))


def test_inputs_that_want_a_gradient_keep_nn_lstm() -> None:
    lstm = th.nn.LSTM(3, 4)
    states = (th.zeros(1, 2, 4), th.zeros(1, 2, 4))
    assert native_lstm.applies(lstm, th.zeros(5, 3), states)
    assert not native_lstm.applies(lstm, th.zeros(5, 3, requires_grad=True), states)
    assert not native_lstm.applies(th.nn.LSTM(3, 4, num_layers=2), th.zeros(5, 3), states)
    assert not native_lstm.applies(lstm.double(), th.zeros(5, 3, dtype=th.float64), states)


def test_without_a_compiler_training_falls_back_with_a_warning(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(native_lstm, "KERNEL", Kernel(native_lstm.KERNEL.source, native_lstm._declare, "falls back"))
    monkeypatch.setenv("CXX", "no-such-compiler-sb3-meta")
    monkeypatch.setenv("SB3_META_CACHE", str(tmp_path))
    with pytest.warns(UserWarning, match="falls back"):
        assert not native_lstm.available()
    assert "no C++ compiler" in str(native_lstm.KERNEL.error)
    lstm = th.nn.LSTM(3, 4)
    x, states = th.rand(6, 3), (th.zeros(1, 2, 4), th.zeros(1, 2, 4))
    assert not native_lstm.applies(lstm, x, states)
    layout, _ = sequence_layout(np.array([0, 4]), 6)
    assert lstm_over_layout(x, states, layout, lstm).shape == (6, 4)  # nn.LSTM's path


def test_a_damaged_cached_library_is_rebuilt(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SB3_META_CACHE", str(tmp_path))
    monkeypatch.setattr(native_lstm, "KERNEL", Kernel(native_lstm.KERNEL.source, native_lstm._declare, "falls back"))
    target = native.library_path(native_lstm.KERNEL.source, native.compiler())
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(b"not a shared library")
    assert native_lstm.available(), native_lstm.KERNEL.error
    assert target.read_bytes()[:4] == b"\x7fELF"
    th.testing.assert_close(native_lstm.packed_lstm(*one_step_case()), one_step_reference())


def one_step_case() -> tuple[th.nn.LSTM, th.Tensor, tuple[th.Tensor, th.Tensor], th.Tensor, th.Tensor]:
    th.manual_seed(0)
    lstm = th.nn.LSTM(3, 2)
    return lstm, th.ones(1, 3), (th.zeros(1, 1, 2), th.zeros(1, 1, 2)), th.tensor([1]), th.tensor([0])


def one_step_reference() -> th.Tensor:
    lstm, x, states, _, _ = one_step_case()
    with th.no_grad():
        return lstm(x.unsqueeze(1), states)[0][0]


SHARED = dict(shared_lstm=True, enable_critic_lstm=False)
HEADS = {
    "tanh 2x32": dict(net_arch=[32, 32]),
    "relu, unequal heads": dict(net_arch=dict(pi=[24], vf=[16, 8]), activation_fn=th.nn.ReLU),
    "no hidden layers": dict(net_arch=[]),
}


MEMORYLESS = dict(shared_lstm=False, enable_critic_lstm=False)  # sb3-contrib's linear critic on the features


def shared_policy(action_space: spaces.Space, critic: dict = SHARED, **kwargs: Any) -> MlpLstmPolicy:
    observation_space = spaces.Box(-1.0, 1.0, (23,), np.float32)
    # hidden 20: 80 gate rows, so the sparse projection runs one block of 64 and a tail of 16
    policy = MlpLstmPolicy(observation_space, action_space, lambda _: 1e-3, lstm_hidden_size=20, **critic, **kwargs)
    with th.no_grad():
        if isinstance(action_space, spaces.Box):
            policy.log_std.copy_(th.linspace(-0.5, 0.5, action_space.shape[0]))
    return policy


def torch_and_compiled_steps(policy: MlpLstmPolicy, obs: th.Tensor, states: RNNStates, starts: th.Tensor | None) -> Any:
    """collect_step by torch's heads (the plan refused) and by the compiled step, from the same random state."""
    steps = []
    for compiled in (False, True):
        th.manual_seed(11)
        if compiled:
            assert policy._step_plan(obs, states.pi) is not None
            steps.append(policy.collect_step(obs, states, starts))
        else:
            with pytest.MonkeyPatch.context() as patch:
                patch.setattr(policy, "_step_plan", lambda *_: None)
                steps.append(policy.collect_step(obs, states, starts))
    return steps


def assert_same_step(got: Any, want: Any) -> None:
    assert th.equal(got[0], want[0])  # the same random draws give the same actions
    for mine, theirs in zip((*got[1:3], *got[3].pi, *got[3].vf), (*want[1:3], *want[3].pi, *want[3].vf), strict=True):
        assert mine.shape == theirs.shape
        th.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dense", [False, True], ids=["sparse input", "dense input"])
@pytest.mark.parametrize("heads", HEADS.values(), ids=HEADS.keys())
@pytest.mark.parametrize(
    "action_space", [spaces.Discrete(5), spaces.Box(-1.0, 1.0, (3,), np.float32)], ids=["discrete", "box"]
)
@pytest.mark.parametrize("critic", [SHARED, MEMORYLESS], ids=["shared LSTM", "no memory"])
def test_compiled_collection_step_computes_the_torch_step(
    action_space: spaces.Space, heads: dict, dense: bool, critic: dict
) -> None:
    th.manual_seed(0)
    policy = shared_policy(action_space, critic, **heads)
    obs = inputs(9, 23, dense, seed=2)
    states = RNNStates(*[(0.5 * th.randn(1, 9, 20), 0.5 * th.randn(1, 9, 20))] * 2)
    for starts in (None, th.tensor([1.0, 0, 0, 1, 0, 0, 0, 0, 1])):
        want, got = torch_and_compiled_steps(policy, obs, states, starts)
        assert_same_step(got, want)
    assert not th.allclose(got[3].pi[0][0, 1], states.pi[0][0, 1])


def test_compiled_collection_step_follows_the_parameters() -> None:
    th.manual_seed(0)
    policy = shared_policy(spaces.Discrete(4), net_arch=[16])
    obs = inputs(6, 23, dense=False, seed=4)
    states = RNNStates(*[(th.randn(1, 6, 20), th.randn(1, 6, 20))] * 2)
    before = torch_and_compiled_steps(policy, obs, states, None)[1]
    policy.load_state_dict({name: 1.5 * value for name, value in policy.state_dict().items()})  # in place
    want, got = torch_and_compiled_steps(policy, obs, states, None)
    assert_same_step(got, want)
    assert not th.allclose(got[1], before[1])
    policy.value_net = th.nn.Linear(16, 1)  # a new module: a new plan
    want, got = torch_and_compiled_steps(policy, obs, states, None)
    assert_same_step(got, want)
    policy.mlp_extractor.policy_net[0] = th.nn.Linear(20, 16)
    want, got = torch_and_compiled_steps(policy, obs, states, None)
    assert_same_step(got, want)


def test_the_compiled_collection_step_needs_a_shared_lstm_and_plain_heads() -> None:
    obs, states = th.zeros(2, 23), (th.zeros(1, 2, 20), th.zeros(1, 2, 20))
    assert shared_policy(spaces.Discrete(3))._step_plan(obs, states) is not None
    observation_space, actions = spaces.Box(-1.0, 1.0, (23,), np.float32), spaces.Discrete(3)
    own_critic = MlpLstmPolicy(observation_space, actions, lambda _: 1e-3, lstm_hidden_size=20)
    assert own_critic._step_plan(obs, states) is None
    assert shared_policy(actions, MEMORYLESS)._step_plan(obs, states) is not None
    separate_features = shared_policy(actions, MEMORYLESS, share_features_extractor=False)
    assert separate_features._step_plan(obs, states) is None
    layer_norm = shared_policy(spaces.Discrete(3), net_arch=[8])
    layer_norm.mlp_extractor.policy_net.append(th.nn.LayerNorm(8))
    assert layer_norm._step_plan(obs, states) is None
    assert shared_policy(spaces.Discrete(3))._step_plan(obs.double(), states) is None


def reference_log_probs(model: RL2, state: dict[str, th.Tensor], rollout: dict[str, np.ndarray]) -> th.Tensor:
    """The log-probabilities of a rollout's actions under the weights ``state``, by torch's own modules and
    ``lstm_cell`` from the LSTM states the buffer recorded (none of RL2's fast paths)."""
    reference = MlpLstmPolicy(model.observation_space, model.action_space, lambda _: 0.0, **model.policy_kwargs)
    reference.load_state_dict(state)
    lstm = reference.lstm_actor
    weights = (lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
    keep = th.as_tensor(1.0 - rollout["episode_starts"], dtype=th.float32)[..., None]
    hidden = th.as_tensor(rollout["hidden_states_pi"])[:, 0] * keep
    cell = th.as_tensor(rollout["cell_states_pi"])[:, 0] * keep
    obs = th.as_tensor(rollout["observations"])
    with th.no_grad():
        h, _ = th.lstm_cell(obs.flatten(0, 1), (hidden.flatten(0, 1), cell.flatten(0, 1)), *weights)
        logits = reference.action_net(reference.mlp_extractor.policy_net(h))
        actions = th.as_tensor(rollout["actions"]).long().flatten()
        return th.log_softmax(logits, -1).gather(-1, actions[:, None]).view(keep.shape[:2])


def test_each_rollout_is_collected_with_the_weights_of_the_last_update() -> None:
    # torch's fused Adam, RL2's default optimizer, updates the parameters without moving their version counters,
    # which is how the compiled step's kept copies of the LSTM weights see changes
    model = RL2(
        "MlpLstmPolicy", bandit_trials(4), episodes_per_trial=3, explore_episodes=1, n_steps=9, seed=0, eval_freq=0
    )
    assert model.policy.optimizer.param_groups[0]["fused"]
    weights_used, rollouts = [], []
    train = model.train

    def record_then_train() -> None:
        weights_used.append(copy.deepcopy(model.policy.state_dict()))
        names = ("observations", "actions", "episode_starts", "log_probs", "hidden_states_pi", "cell_states_pi")
        rollouts.append({name: getattr(model.rollout_buffer, name).copy() for name in names})
        train()

    model.train = record_then_train  # type: ignore[method-assign]
    model.learn(3 * 9 * 4)
    assert len(rollouts) == 3
    for index, rollout in enumerate(rollouts):
        want = reference_log_probs(model, weights_used[index], rollout)
        th.testing.assert_close(th.as_tensor(rollout["log_probs"]), want, rtol=1e-5, atol=1e-5)
        if index:  # control: the weights before the last update give other log-probabilities
            stale = reference_log_probs(model, weights_used[index - 1], rollout)
            assert not th.allclose(th.as_tensor(rollout["log_probs"]), stale, atol=1e-5)


def test_evaluation_drops_the_kept_lstm_weights_first() -> None:
    pytest.importorskip("krazy_gym")
    model = RL2("MlpLstmPolicy", "KrazyWorld-v0", n_envs=2, n_steps=8, seed=0, eval_freq=0)
    lstm = model.policy.lstm_actor
    x = th.zeros(2, lstm.input_size)
    native_lstm.lstm_step(lstm, x, (th.zeros(1, 2, lstm.hidden_size), th.zeros(1, 2, lstm.hidden_size)))
    for parameter in model.policy.parameters():  # a fused Adam step: new weights, the same version counters
        parameter.grad = th.ones_like(parameter)
    versions = [p._version for p in lstm.parameters()]
    model.policy.optimizer.step()
    assert [p._version for p in lstm.parameters()] == versions
    kept = native_lstm._STEP_WEIGHTS[lstm][1][1]
    assert not th.equal(kept, lstm.weight_ih_l0.t())  # what the step would use without being told
    evaluation.run_trials(model, model._eval_env(2), model.held_out_tasks()[:2], deterministic=True, seed=0)
    th.testing.assert_close(native_lstm._STEP_WEIGHTS[lstm][1][1], lstm.weight_ih_l0.t(), rtol=0, atol=0)


def test_compiled_collection_step_of_an_lstm_without_biases() -> None:
    th.manual_seed(0)
    policy = shared_policy(spaces.Discrete(4), net_arch=[16], lstm_kwargs=dict(bias=False))
    assert not policy.lstm_actor.bias
    obs = inputs(7, 23, dense=False, seed=6)
    states = RNNStates(*[(th.randn(1, 7, 20), th.randn(1, 7, 20))] * 2)
    want, got = torch_and_compiled_steps(policy, obs, states, th.tensor([0.0, 1, 0, 0, 0, 0, 1]))
    assert_same_step(got, want)
    assert native_lstm.step_plan(policy, *plan_modules(policy)) is native_lstm.step_plan(policy, *plan_modules(policy))


def plan_modules(policy: MlpLstmPolicy) -> tuple[Any, ...]:
    actor = (policy.mlp_extractor.policy_net, policy.action_net)
    return policy.lstm_actor, actor, (policy.mlp_extractor.value_net, policy.value_net)


def test_both_kernels_read_a_chain_of_layers_the_same_way() -> None:
    """``fold_activations`` (both kernels' Python sides): each linear layer with the activation after it; refused:
    an activation first or twice in a row, another kind of layer, no linear layer, and ``Identity`` where the
    caller does not allow it (RL2's heads: ``head_layers``) while the MAML family's chains skip it."""
    first, second = th.nn.Linear(3, 4), th.nn.Linear(4, 2)
    tanh, relu, identity = th.nn.Tanh(), th.nn.ReLU(), th.nn.Identity()

    def fold(*layers: th.nn.Module, allow_identity: bool = True) -> list[tuple[th.nn.Module, int]] | None:
        keyed = [(layer if isinstance(layer, th.nn.Linear) else None, layer) for layer in layers]
        return native.fold_activations(keyed, allow_identity)

    assert fold(first, tanh, second) == [(first, 1), (second, 0)]
    assert fold(first, relu, second, tanh) == [(first, 2), (second, 1)]
    assert fold(first, identity, second, tanh) == [(first, 0), (second, 1)]
    assert fold(first, identity, second, allow_identity=False) is None
    for refused in ((tanh, first), (first, tanh, relu), (first, th.nn.Dropout(), second), (tanh,), ()):
        assert fold(*refused) is None, refused
    assert native_lstm.head_layers((th.nn.Sequential(first, tanh), second)) == [(first, 1), (second, 0)]
    assert native_lstm.head_layers((th.nn.Sequential(first, identity), second)) is None
