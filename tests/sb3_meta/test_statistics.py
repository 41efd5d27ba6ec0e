"""The interquartile mean, the stratified bootstrap and the probability of improvement of the experiment."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_meta.experiments.statistics import (
    interval_estimate,
    iqm,
    mean,
    paired_gain,
    probability_of_improvement,
    stratified_resample,
)


def test_iqm_drops_the_lowest_and_highest_quarter() -> None:
    assert iqm(np.array([[100.0, 1.0, 2.0, 3.0], [4.0, 5.0, 6.0, -50.0]])) == pytest.approx(3.5)  # mean of 2..5
    assert iqm(np.array([7.0])) == 7.0
    rng = np.random.default_rng(0)
    values = rng.normal(size=101)
    trimmed = np.sort(values)[25:76]
    assert iqm(values) == pytest.approx(trimmed.mean())


def test_probability_of_improvement_counts_pairs_per_task_and_ties_half() -> None:
    x = np.array([[1.0, 0.0], [3.0, 0.0]])
    y = np.array([[2.0, 0.0], [2.0, 0.0]])
    # task 0: x beats y in 2 of 4 pairs; task 1: all ties, 0.5
    assert probability_of_improvement(x, y) == pytest.approx((0.5 + 0.5) / 2)
    assert probability_of_improvement(y + 10, y) == 1.0 and probability_of_improvement(y, y + 10) == 0.0
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement(np.ones((2, 3)), np.ones((2, 2)))


def test_stratified_resample_draws_runs_within_each_task() -> None:
    scores = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    replicate = stratified_resample(scores, np.random.default_rng(1))
    assert replicate.shape == scores.shape
    assert set(replicate[:, 0]) <= {0.0, 1.0, 2.0} and set(replicate[:, 1]) <= {10.0, 11.0, 12.0}


def test_bootstrap_interval_covers_the_true_mean_at_about_the_nominal_rate() -> None:
    rng = np.random.default_rng(2)
    covered = 0
    for trial in range(100):
        scores = rng.normal(1.0, 1.0, size=(8, 4))
        estimate = interval_estimate(mean, scores, reps=300, seed=trial)
        assert estimate.low <= estimate.value <= estimate.high
        covered += estimate.low <= 1.0 <= estimate.high
    assert 85 <= covered <= 100  # percentile intervals of 8 runs undercover a little


def test_paired_gain_is_the_mean_difference_and_its_interval_excludes_zero_for_a_clear_gain() -> None:
    rng = np.random.default_rng(3)
    control = rng.uniform(0, 0.2, size=(5, 64))
    adapted = control + 0.3 + rng.normal(0, 0.05, size=(5, 64))
    gain = paired_gain(adapted, control, reps=500)
    assert gain.value == pytest.approx(float((adapted - control).mean()))
    assert gain.excludes(0.0) and gain.low > 0.25
    null = paired_gain(control + rng.normal(0, 0.05, size=(5, 64)), control, reps=500)
    assert not null.excludes(0.0)
    with pytest.raises(ValueError, match="same shape"):
        paired_gain(adapted, control[:2])
    with pytest.raises(ValueError, match="NaN"):
        paired_gain(adapted * np.nan, control)
