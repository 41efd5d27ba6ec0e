"""The meta-objective on each task's distinct observations (``unique_rows``) equals it on the whole batch:
the grouping is exact, the outputs and the gradients through a second-order inner step are the same, and EMAML's
meta-gradient and logged statistics on Krazy World are unchanged."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_meta import EMAML
from sb3_meta.common import functional
from sb3_meta.common.functional import (
    ActionDistribution,
    PolicyOutputs,
    inner_sgd_step,
    stack_for_tasks,
    task_batched_outputs,
    unique_rows,
)
from tests.sb3_meta.test_maml_fast_path import (
    ACTION_SPACES,
    BOX_OBS,
    LinearExtractor,
    make_policy,
    per_task_parameters,
)

N_TASKS, BATCH, DISTINCT = 3, 40, 6


def repeated_observations(generator: th.Generator) -> th.Tensor:
    """``[N_TASKS, BATCH, 3]``: each task's rows drawn from its own ``DISTINCT`` values, in random order."""
    values = th.rand(N_TASKS, DISTINCT, 3, generator=generator) * 2 - 1
    picks = th.randint(0, DISTINCT, (N_TASKS, BATCH), generator=generator)
    return th.stack([values[i, picks[i]] for i in range(N_TASKS)])


def test_unique_rows_group_every_entry_with_its_equal_rows() -> None:
    obs = repeated_observations(th.Generator().manual_seed(0))
    unique = unique_rows(obs)
    assert unique is not None
    distinct = max(len({tuple(row) for row in obs[i].tolist()}) for i in range(N_TASKS))
    assert unique.observations.shape == (N_TASKS, distinct, 3)
    assert th.equal(unique.spread(unique.observations), obs)
    for i in range(N_TASKS):  # each task's rows come from that task only
        rows = unique.inverse.reshape(N_TASKS, BATCH)[i]
        assert bool(((rows >= i * distinct) & (rows < (i + 1) * distinct)).all())


def test_unique_rows_gives_up_where_it_does_not_pay_or_keys_collide(monkeypatch: pytest.MonkeyPatch) -> None:
    generator = th.Generator().manual_seed(1)
    assert unique_rows(th.rand(N_TASKS, BATCH, 3, generator=generator)) is None  # all rows distinct
    assert unique_rows({"a": repeated_observations(generator)}) is None
    big = th.zeros(N_TASKS, BATCH, functional.UNIQUE_ROWS_MAX_ENTRIES + 1)
    assert unique_rows(big) is None
    # a projection that maps every row to the same key: the check of each row against its group refuses it
    monkeypatch.setattr(functional, "_projection", lambda size, device: th.zeros(2, size))
    assert unique_rows(repeated_observations(generator)) is None
    assert unique_rows(th.ones(N_TASKS, BATCH, 3)) is not None  # really equal rows are still grouped


def sample_actions(action_space: spaces.Space, seed: int) -> th.Tensor:
    action_space.seed(seed)
    actions = th.as_tensor(np.stack([action_space.sample() for _ in range(N_TASKS * BATCH)]))
    actions = actions.reshape(N_TASKS, BATCH, *actions.shape[1:])
    return actions.float() if isinstance(action_space, spaces.MultiBinary) else actions


def meta_gradient(policy: Any, action_space: spaces.Space, first_order: bool, deduplicate: bool) -> list[th.Tensor]:
    """∇θ of a MAML-style loss (VPG inner step, VPG + value + entropy loss after it) on repeated observations."""
    module = PolicyOutputs(policy, with_values=True)
    distribution = ActionDistribution(action_space)
    generator = th.Generator().manual_seed(2)
    theta, shared = per_task_parameters(policy)
    obs, post_obs = repeated_observations(generator), repeated_observations(generator)
    pre_unique, post_unique = (unique_rows(o) if deduplicate else None for o in (obs, post_obs))
    assert (pre_unique is not None) == deduplicate
    actions, post_actions = sample_actions(action_space, 3), sample_actions(action_space, 4)
    advantages = th.randn(N_TASKS, BATCH, generator=generator)
    params = stack_for_tasks(theta, N_TASKS)
    outputs = task_batched_outputs(module, params, shared, obs, pre_unique)
    inner_losses = -(distribution.log_prob(outputs, actions) * advantages).mean(dim=1)
    adapted, _ = inner_sgd_step(params, inner_losses, 0.5, max_grad_norm=1.0, first_order=first_order)
    post = task_batched_outputs(module, adapted, shared, post_obs, post_unique)
    loss = -(distribution.log_prob(post, post_actions) * advantages.flip(1)).mean()
    # the E-MAML term's shape: a per-task weight times the pre-update log-likelihood
    loss = loss - (advantages.mean(1) * distribution.log_prob(outputs, actions).sum(1)).mean()
    loss = loss + post["value"].pow(2).mean() - 0.01 * distribution.entropy(post).mean()
    leaves = [*theta.values(), *shared.values()]
    return list(th.autograd.grad(loss, leaves, allow_unused=True, materialize_grads=True))


@pytest.mark.parametrize("action_space", ACTION_SPACES, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("first_order", [False, True])
def test_gradients_on_distinct_rows_equal_the_whole_batch(action_space: spaces.Space, first_order: bool) -> None:
    policy = make_policy(BOX_OBS, action_space, net_arch=[8, 8])
    fast = meta_gradient(policy, action_space, first_order, deduplicate=True)
    full = meta_gradient(policy, action_space, first_order, deduplicate=False)
    assert all(g.abs().sum() > 0 for g in full[:4])
    for g_fast, g_full in zip(fast, full, strict=True):
        assert th.allclose(g_fast, g_full, atol=1e-6, rtol=1e-5)


def test_outputs_on_distinct_rows_equal_the_whole_batch_on_the_vmap_path() -> None:
    policy = make_policy(BOX_OBS, spaces.Discrete(3), features_extractor_class=LinearExtractor)
    module = PolicyOutputs(policy, with_values=True)
    assert module.mlp_layers is None
    theta, shared = per_task_parameters(policy)
    generator = th.Generator().manual_seed(5)
    adapted = {n: p + 0.2 * th.randn(p.shape, generator=generator) for n, p in stack_for_tasks(theta, N_TASKS).items()}
    obs = repeated_observations(generator)
    fast = task_batched_outputs(module, adapted, shared, obs, unique_rows(obs))
    full = task_batched_outputs(module, adapted, shared, obs)
    assert fast.keys() == full.keys() == {"action", "value"}
    for key in full:
        assert th.allclose(fast[key], full[key], atol=1e-6), key


def emaml_gradient_and_logs(monkeypatch: pytest.MonkeyPatch, deduplicate: bool) -> tuple[th.Tensor, dict]:
    if not deduplicate:
        monkeypatch.setattr("sb3_meta.maml.sampling.unique_rows", lambda observation: None)
    model = EMAML("MlpPolicy", "KrazyWorld-v0", n_tasks=4, n_steps_per_task=200, eval_freq=0, seed=3)
    data = model._collect_meta_batch(
        model._require_env(), model._sample_training_tasks(), 1, model._generator, keep_chain=True
    )
    assert (data.pre_update[0].rollout.unique_observations() is not None) == deduplicate
    loss, logs = model._meta_objective(data)
    grads = th.autograd.grad(loss, list(model.policy.parameters()), allow_unused=True, materialize_grads=True)
    return th.cat([g.reshape(-1) for g in grads]), logs


def test_emaml_meta_gradient_and_statistics_unchanged_on_krazy_world(monkeypatch: pytest.MonkeyPatch) -> None:
    fast, fast_logs = emaml_gradient_and_logs(monkeypatch, deduplicate=True)
    full, full_logs = emaml_gradient_and_logs(monkeypatch, deduplicate=False)
    assert fast.abs().sum() > 0
    assert th.allclose(fast, full, atol=1e-7, rtol=1e-4)
    assert fast_logs.keys() == full_logs.keys()
    assert {"exploration_grad_ratio", "exploration_snr", "maml_term_snr"} <= fast_logs.keys()
    for key, value in full_logs.items():
        assert fast_logs[key] == pytest.approx(value, rel=1e-4, abs=1e-7), key


def test_linear_baseline_advantages_on_distinct_rows_equal_the_whole_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    model = EMAML("MlpPolicy", "KrazyWorld-v0", n_tasks=4, n_steps_per_task=200, eval_freq=0, seed=6)
    tasks = model._sample_training_tasks()
    shared = {name: p.detach() for name, p in model._theta()[1].items()}
    pre = model._sampler.collect(model._require_env(), tasks, None, shared, model._generator)
    post = model._sampler.collect(model._require_env(), tasks, None, shared, model._generator)
    assert pre is not None and post is not None and pre.unique_observations() is not None
    grouped = [model._advantages(pre), model._advantages(post, fit_on=[pre])]
    for rollout in (pre, post):
        rollout._unique, rollout.baseline_weights = None, None  # as if no rows repeated: the full features
    full = [model._advantages(pre), model._advantages(post, fit_on=[pre])]
    for fast, slow in zip(grouped, full, strict=True):
        assert th.allclose(fast.advantages, slow.advantages, atol=1e-4)
        assert th.allclose(fast.returns, slow.returns, atol=1e-5)
    assert not th.allclose(full[0].advantages, full[1].advantages)
