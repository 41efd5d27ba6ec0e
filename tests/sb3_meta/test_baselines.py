"""The per-task linear baseline: exact ridge weights, and robust to torch thread-count changes; the return and
GAE recursions equal their plain torch loops."""

import subprocess
import sys

import pytest
import torch as th

from sb3_meta.common.baselines import LinearFeatureBaseline, discounted_returns, generalized_advantages


def test_fit_matches_a_direct_ridge_solve_and_predicts_linear_targets():
    generator = th.Generator().manual_seed(0)
    features = th.randn(3, 400, 5, generator=generator)
    true_weights = th.randn(3, 5, generator=generator, dtype=th.float64)
    returns = (features.double() @ true_weights.unsqueeze(-1)).squeeze(-1).float()
    baseline = LinearFeatureBaseline(reg_coeff=1e-8)
    weights = baseline.fit(features, returns)
    assert th.allclose(weights, true_weights, atol=1e-4)
    assert th.allclose(baseline.predict(features, weights), returns, atol=1e-3)


def _one_hot_features(baseline: LinearFeatureBaseline, n_tasks: int, steps: int, generator: th.Generator) -> th.Tensor:
    """A maze-like batch: 7 one-hot entries among 415 per step, the episode's time step cycling over 16."""
    obs = th.zeros(n_tasks, steps, 415)
    for _ in range(7):
        obs.scatter_(2, th.randint(0, 413, (n_tasks, steps, 1), generator=generator), 1.0)
    return baseline.features(obs, th.arange(steps).remainder(16).float().expand(n_tasks, steps))


def test_fewer_steps_than_features_give_the_exact_ridge_weights(monkeypatch: pytest.MonkeyPatch) -> None:
    # w = Fᵀ(FFᵀ + λI)⁻¹y is the ridge solution (FᵀF + λI)⁻¹Fᵀy; in float64 it matches a float64 solve of the
    # normal equations, which float32 normal equations of one-hot features (the other path) miss by ~3e-2.
    generator = th.Generator().manual_seed(3)
    baseline = LinearFeatureBaseline()
    features = _one_hot_features(baseline, 4, 128, generator)
    returns = th.randn(4, 128, generator=generator)
    assert features.shape[1] < features.shape[2]
    weights = baseline.fit(features, returns)
    f, y = features.double(), returns.double()
    gram = f.transpose(1, 2) @ f
    scale = gram.diagonal(dim1=1, dim2=2).mean(dim=1).reshape(-1, 1, 1)
    ridge = gram + baseline.reg_coeff * scale * th.eye(f.shape[2], dtype=th.float64)
    # Cholesky, not th.linalg.solve: torch 2.13's batched LU breaks after a thread-count change in the process
    exact = th.cholesky_solve(f.transpose(1, 2) @ y.unsqueeze(-1), th.linalg.cholesky(ridge))
    assert (weights - exact.squeeze(-1)).abs().max() < 1e-8
    held_out = _one_hot_features(baseline, 4, 128, generator).double()  # values off the fitted rows agree too
    difference = held_out @ weights.unsqueeze(-1) - held_out @ exact
    assert difference.abs().max() < 1e-8
    monkeypatch.setattr(LinearFeatureBaseline, "kernel_form", False)  # the normal equations in float32, as before
    assert (baseline.fit(features, returns) - exact.squeeze(-1)).abs().max() > 1e-3


def test_fit_survives_a_thread_count_change():
    # torch 2.13's batched LU solve fails ("Pivots given to lu_solve...") after set_num_threads(1) then (2); run
    # in a fresh process so that the toggle cannot touch the rest of the session.
    code = """
import torch as th
import pytest

from sb3_meta.common.baselines import LinearFeatureBaseline, discounted_returns, generalized_advantages
th.set_num_threads(1)
th.set_num_threads(2)
features = th.randn(32, 300, 187, generator=th.Generator().manual_seed(1))
weights = LinearFeatureBaseline().fit(features, th.randn(32, 300, generator=th.Generator().manual_seed(2)))
assert weights.shape == (32, 187) and th.isfinite(weights).all() and weights.abs().sum() > 0
print("fit ok")
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "fit ok" in result.stdout, result.stderr[-2000:]


def test_degenerate_features_fall_back_to_regularised_weights():
    features = th.zeros(2, 10, 4)
    weights = LinearFeatureBaseline().fit(features, th.ones(2, 10))
    assert th.equal(weights, th.zeros(2, 4, dtype=th.float64))


def torch_discounted_returns(rewards: th.Tensor, dones: th.Tensor, gamma: float) -> th.Tensor:
    returns, running, not_done = th.zeros_like(rewards), th.zeros_like(rewards[:, 0]), 1.0 - dones.float()
    for t in range(rewards.shape[1] - 1, -1, -1):
        running = rewards[:, t] + gamma * not_done[:, t] * running
        returns[:, t] = running
    return returns


def torch_gae(rewards, values, dones, last_values, gamma, gae_lambda):  # type: ignore[no-untyped-def]
    advantages, running, not_done = th.zeros_like(rewards), th.zeros_like(last_values), 1.0 - dones.float()
    next_values = last_values
    for t in range(rewards.shape[1] - 1, -1, -1):
        delta = rewards[:, t] + gamma * not_done[:, t] * next_values - values[:, t]
        running = delta + gamma * gae_lambda * not_done[:, t] * running
        advantages[:, t] = running
        next_values = values[:, t]
    return advantages, advantages + values


@pytest.mark.parametrize(("gamma", "gae_lambda"), [(0.99, 0.997), (0.9, 0.5), (1.0, 1.0)])
def test_recursions_equal_the_torch_loops_exactly(gamma: float, gae_lambda: float) -> None:
    generator = th.Generator().manual_seed(3)
    rewards = th.randn(12, 37, generator=generator)
    values = th.randn(12, 37, generator=generator)
    dones = th.rand(12, 37, generator=generator) < 0.15
    last_values = th.randn(12, generator=generator)
    returns = discounted_returns(rewards, dones, gamma)
    assert returns.dtype == th.float32 and th.equal(returns, torch_discounted_returns(rewards, dones, gamma))
    advantages, targets = generalized_advantages(rewards, values, dones, last_values, gamma, gae_lambda)
    expected_advantages, expected_targets = torch_gae(rewards, values, dones, last_values, gamma, gae_lambda)
    assert th.equal(advantages, expected_advantages) and th.equal(targets, expected_targets)
    assert not th.equal(advantages, rewards - values)  # the recursion did something


def test_grouped_predict_equals_the_full_features() -> None:
    generator = th.Generator().manual_seed(4)
    n_tasks, n_rows, batch, p = 3, 30, 200, 6
    row_features = th.randn(n_tasks, n_rows, p, generator=generator)
    picks = th.randint(0, n_rows - 2, (n_tasks, batch), generator=generator)  # the last rows are padding
    inverse = (picks + th.arange(n_tasks).unsqueeze(1) * n_rows).reshape(-1)
    time_features = LinearFeatureBaseline.time_features(th.randint(0, 12, (n_tasks, batch), generator=generator))
    returns = th.randn(n_tasks, batch, generator=generator)
    full = th.cat([row_features.reshape(-1, p).index_select(0, inverse).reshape(n_tasks, batch, p), time_features], -1)
    baseline = LinearFeatureBaseline()
    weights = baseline.fit(full, returns)
    predicted = baseline.predict(full, weights)
    grouped = baseline.predict_grouped(row_features, inverse, time_features, weights)
    assert th.allclose(grouped, predicted, rtol=1e-6, atol=1e-7)
    assert predicted.abs().mean() > 0.1
