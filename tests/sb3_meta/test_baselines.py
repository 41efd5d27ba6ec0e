"""The per-task linear baseline: exact ridge weights, and robust to torch thread-count changes."""

import subprocess
import sys

import torch as th

from sb3_meta.common.baselines import LinearFeatureBaseline


def test_fit_matches_a_direct_ridge_solve_and_predicts_linear_targets():
    generator = th.Generator().manual_seed(0)
    features = th.randn(3, 400, 5, generator=generator)
    true_weights = th.randn(3, 5, generator=generator, dtype=th.float64)
    returns = (features.double() @ true_weights.unsqueeze(-1)).squeeze(-1).float()
    baseline = LinearFeatureBaseline(reg_coeff=1e-8)
    weights = baseline.fit(features, returns)
    assert th.allclose(weights, true_weights, atol=1e-4)
    assert th.allclose(baseline.predict(features, weights), returns, atol=1e-3)


def test_fit_survives_a_thread_count_change():
    # torch 2.13's batched LU solve fails ("Pivots given to lu_solve...") after set_num_threads(1) then (2); run
    # in a fresh process so that the toggle cannot touch the rest of the session.
    code = """
import torch as th
from sb3_meta.common.baselines import LinearFeatureBaseline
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
