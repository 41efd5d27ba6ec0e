"""The batched-matmul path of task_batched_outputs equals the general vmap path: outputs, and gradients through
a second-order inner step."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from sb3_meta.common.functional import (
    ActionDistribution,
    PolicyOutputs,
    adapted_parameter_names,
    inner_sgd_step,
    stack_for_tasks,
    task_batched_outputs,
    vmapped_outputs,
)

BOX_OBS = spaces.Box(-1, 1, (3,), dtype=np.float32)
DICT_OBS = spaces.Dict({"a": spaces.Box(-1, 1, (2,), dtype=np.float32), "b": spaces.Discrete(3)})
ACTION_SPACES = [
    spaces.Discrete(3),
    spaces.MultiDiscrete([2, 3]),
    spaces.MultiBinary(2),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
]
N_TASKS, BATCH = 3, 5


class LinearExtractor(BaseFeaturesExtractor):
    """A features extractor with parameters: the policy must take the vmap path."""

    def __init__(self, observation_space: spaces.Box) -> None:
        super().__init__(observation_space, features_dim=4)
        self.linear = th.nn.Linear(int(observation_space.shape[0]), 4)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.relu(self.linear(observations))


def make_policy(observation_space: spaces.Space, action_space: spaces.Space, **kwargs: Any) -> ActorCriticPolicy:
    th.manual_seed(0)
    policy_class = MultiInputActorCriticPolicy if isinstance(observation_space, spaces.Dict) else ActorCriticPolicy
    policy = policy_class(observation_space, action_space, lambda _: 1e-3, **kwargs)
    with th.no_grad():  # away from the orthogonal initialisation, so that every parameter matters
        for p in policy.parameters():
            p.add_(0.3 * th.randn_like(p))
    return policy


def observations(observation_space: spaces.Space, generator: th.Generator) -> Any:
    if isinstance(observation_space, spaces.Dict):
        return {
            "a": th.rand(N_TASKS, BATCH, 2, generator=generator) * 2 - 1,
            "b": th.randint(0, 3, (N_TASKS, BATCH), generator=generator),
        }
    return th.rand(N_TASKS, BATCH, 3, generator=generator) * 2 - 1


def per_task_parameters(policy: ActorCriticPolicy) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor]]:
    """θ (leaf tensors) and the shared parameters."""
    named = dict(policy.named_parameters())
    names = adapted_parameter_names(policy)
    theta = {name: named[name].detach().clone().requires_grad_(True) for name in names}
    shared = {name: p.detach().clone().requires_grad_(True) for name, p in named.items() if name not in names}
    return theta, shared


def sample_actions(action_space: spaces.Space, generator: th.Generator) -> th.Tensor:
    rng = np.random.default_rng(int(th.randint(0, 2**31, (1,), generator=generator)))
    action_space.seed(int(rng.integers(2**31)))
    actions = th.as_tensor(np.stack([action_space.sample() for _ in range(N_TASKS * BATCH)]))
    actions = actions.reshape(N_TASKS, BATCH, *actions.shape[1:])
    return actions.float() if isinstance(action_space, spaces.MultiBinary) else actions


CASES = [(BOX_OBS, space, {}) for space in ACTION_SPACES] + [
    (BOX_OBS, spaces.Discrete(3), {"share_features_extractor": False}),
    (BOX_OBS, spaces.Discrete(3), {"net_arch": {"pi": [8, 6], "vf": [5]}, "activation_fn": th.nn.ReLU}),
    (BOX_OBS, spaces.Discrete(3), {"net_arch": {"pi": [], "vf": []}}),
    (DICT_OBS, spaces.Discrete(3), {}),
]


@pytest.mark.parametrize(("observation_space", "action_space", "kwargs"), CASES)
@pytest.mark.parametrize("with_values", [True, False])
def test_batched_matmul_outputs_equal_vmap(
    observation_space: spaces.Space, action_space: spaces.Space, kwargs: dict[str, Any], with_values: bool
) -> None:
    policy = make_policy(observation_space, action_space, **kwargs)
    module = PolicyOutputs(policy, with_values=with_values)
    assert module.mlp_layers is not None  # every case here is an MLP policy: the fast path is taken
    generator = th.Generator().manual_seed(1)
    theta, shared = per_task_parameters(policy)
    adapted = {n: p + 0.2 * th.randn(p.shape, generator=generator) for n, p in stack_for_tasks(theta, N_TASKS).items()}
    obs = observations(observation_space, generator)
    fast = task_batched_outputs(module, adapted, shared, obs)
    general = vmapped_outputs(module, adapted, shared, obs)
    assert (
        fast.keys()
        == general.keys()
        == ({"action", "value"} if with_values else {"action"})
        | ({"log_std"} if isinstance(action_space, spaces.Box) else set())
    )
    for key in general:
        assert fast[key].shape == general[key].shape
        assert th.allclose(fast[key], general[key], atol=1e-5), key
    # and each task's slice is the plain policy under that task's parameters
    for i in range(N_TASKS):
        task_obs = {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]
        with th.no_grad():
            for name, p in policy.named_parameters():
                p.copy_(adapted[name][i] if name in adapted else shared[name])
            assert th.allclose(fast["action"][i], module(task_obs)["action"], atol=1e-5)


def meta_gradient(
    outputs_of: Any, policy: ActorCriticPolicy, action_space: spaces.Space, first_order: bool
) -> list[th.Tensor]:
    """∇θ of a MAML-style loss: a VPG inner step per task, then a VPG + value loss at the adapted parameters."""
    module = PolicyOutputs(policy, with_values=True)
    distribution = ActionDistribution(action_space)
    generator = th.Generator().manual_seed(2)
    theta, shared = per_task_parameters(policy)
    obs, post_obs = observations(policy.observation_space, generator), observations(policy.observation_space, generator)
    actions, post_actions = sample_actions(action_space, generator), sample_actions(action_space, generator)
    advantages = th.randn(N_TASKS, BATCH, generator=generator)
    params = stack_for_tasks(theta, N_TASKS)
    outputs = outputs_of(module, params, shared, obs)
    inner_losses = -(distribution.log_prob(outputs, actions) * advantages).mean(dim=1)
    adapted, _ = inner_sgd_step(params, inner_losses, 0.5, max_grad_norm=1.0, first_order=first_order)
    post = outputs_of(module, adapted, shared, post_obs)
    loss = -(distribution.log_prob(post, post_actions) * advantages.flip(1)).mean()
    loss = loss + post["value"].pow(2).mean() - 0.01 * distribution.entropy(post).mean()
    leaves = [*theta.values(), *shared.values()]
    return list(th.autograd.grad(loss, leaves, allow_unused=True, materialize_grads=True))


@pytest.mark.parametrize("action_space", ACTION_SPACES, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("first_order", [False, True])
def test_gradients_through_the_inner_step_equal_vmap(action_space: spaces.Space, first_order: bool) -> None:
    policy = make_policy(BOX_OBS, action_space, net_arch=[8, 8])
    fast = meta_gradient(task_batched_outputs, policy, action_space, first_order)
    general = meta_gradient(vmapped_outputs, policy, action_space, first_order)
    assert any(g.abs().sum() > 0 for g in general)
    for g_fast, g_general in zip(fast, general, strict=True):
        assert th.allclose(g_fast, g_general, atol=1e-5, rtol=1e-4)


def test_a_policy_with_extractor_parameters_takes_the_vmap_path() -> None:
    policy = make_policy(BOX_OBS, spaces.Discrete(3), features_extractor_class=LinearExtractor)
    module = PolicyOutputs(policy, with_values=True)
    assert module.mlp_layers is None
    theta, shared = per_task_parameters(policy)
    assert any(name.startswith("features_extractor.") for name in theta)  # the extractor is adapted per task
    generator = th.Generator().manual_seed(3)
    adapted = {n: p + 0.2 * th.randn(p.shape, generator=generator) for n, p in stack_for_tasks(theta, N_TASKS).items()}
    obs = observations(BOX_OBS, generator)
    outputs = task_batched_outputs(module, adapted, shared, obs)
    assert th.equal(outputs["action"], vmapped_outputs(module, adapted, shared, obs)["action"])


@pytest.mark.parametrize("action_space", ACTION_SPACES, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("deterministic", [False, True])
def test_sample_with_log_prob_equals_sample_then_log_prob(action_space: spaces.Space, deterministic: bool) -> None:
    policy = make_policy(BOX_OBS, action_space)
    outputs = PolicyOutputs(policy, with_values=False)(th.rand(64, 3) * 2 - 1)
    distribution = ActionDistribution(action_space)
    actions, log_prob = distribution.sample_with_log_prob(outputs, th.Generator().manual_seed(4), deterministic)
    expected = distribution.sample(outputs, th.Generator().manual_seed(4), deterministic)
    assert th.equal(actions, expected)
    assert th.equal(log_prob, distribution.log_prob(outputs, expected))
    assert deterministic or len({tuple(row) for row in actions.reshape(64, -1).tolist()}) > 1  # draws vary


def test_discrete_draws_equal_torch_multinomial_for_the_same_generator() -> None:
    """The sampling loop's draw replicates ``th.multinomial(probs, 1)``: same picks, same generator state after."""
    distribution = ActionDistribution(spaces.Discrete(5))
    ours, reference = th.Generator().manual_seed(7), th.Generator().manual_seed(7)
    logits_source = th.Generator().manual_seed(8)
    for _ in range(50):
        logits = 3 * th.randn(256, 5, generator=logits_source)
        actions, _ = distribution.sample_with_log_prob({"action": logits}, ours)
        expected = th.multinomial(th.softmax(logits, dim=-1), 1, generator=reference).squeeze(-1)
        assert th.equal(actions, expected)
    assert th.equal(ours.get_state(), reference.get_state())


def test_multinomial_one_draws_as_torch_multinomial_from_the_global_generator() -> None:
    """Without a generator (RL2's collection step): the same picks as ``th.multinomial(probs, 1, True)`` and the
    global generator in the same state after, also for rows with zeros and one-hot rows."""
    from sb3_meta.common.functional import multinomial_one

    probs = th.softmax(4 * th.randn(128, 6, generator=th.Generator().manual_seed(9)), dim=-1)
    probs[:8, :3] = 0.0
    probs[8:12] = th.eye(6)[:4]
    probs = probs / probs.sum(-1, keepdim=True)
    for seed in range(5):
        th.manual_seed(seed)
        expected = th.multinomial(probs, 1, True)
        state = th.get_rng_state()
        th.manual_seed(seed)
        picks = multinomial_one(probs)
        assert th.equal(picks, expected) and th.equal(th.get_rng_state(), state)
        assert (probs.gather(-1, picks) > 0).all()


def test_rollout_episode_returns_equal_a_recomputation_from_its_rewards() -> None:
    """The sampling loop's episode bookkeeping: each task's returns, in the order the episodes ended, are the sums
    of its sub-envs' rewards between episode ends; a task without an ended episode counts its running mean."""
    from sb3_meta import EMAML

    model = EMAML("MlpPolicy", "KrazyWorld-v0", n_tasks=3, n_steps_per_task=60, eval_freq=0, seed=4)
    tasks = model._sample_training_tasks()
    shared = {name: p.detach() for name, p in model._theta()[1].items()}
    rollout = model._sampler.collect(model._require_env(), tasks, None, shared, model._generator)
    assert rollout is not None
    rewards, dones = rollout.rewards.double().numpy(), rollout.dones.numpy()
    per_env = model.envs_per_task
    expected: list[list[float]] = [[] for _ in tasks]
    running = np.zeros(rewards.shape[0])
    for step in range(rewards.shape[1]):
        running += rewards[:, step]
        for j in np.flatnonzero(dones[:, step]):
            expected[j // per_env].append(running[j])
            running[j] = 0.0
    n_ended = sum(len(returns) for returns in expected)
    assert n_ended > len(tasks)  # episodes did end
    for task, returns in enumerate(expected):
        if not returns:
            returns.append(running[task * per_env : (task + 1) * per_env].mean())
        assert rollout.episode_returns[task] == pytest.approx(returns, abs=1e-6)
    assert sum(len(stats) for stats in rollout.episode_stats) == n_ended  # Krazy World reports each episode's stats
