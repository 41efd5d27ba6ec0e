"""Aggregate statistics over runs that a reviewer accepts (Agarwal et al. 2021, "Deep RL at the Edge of the
Statistical Precipice"): the interquartile mean, stratified-bootstrap confidence intervals and the probability
of improvement, on score matrices ``[n_runs, n_tasks]`` (one row per seed, one column per held-out task).

This is a small numpy implementation of what the ``rliable`` package computes (``metrics.aggregate_iqm``,
``library.get_interval_estimates`` with its stratified bootstrap, ``metrics.probability_of_improvement``):
``rliable`` 1.2.0 does not import with the pandas 3 that pip resolves for it (its ``arch`` dependency fails at
import), so it is not used. The stratified bootstrap resamples runs with replacement independently within each
task (column), as rliable does, and gives percentile intervals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Statistic = Callable[..., float]


def _matrix(scores: np.ndarray | list[list[float]], name: str = "scores") -> np.ndarray:
    array = np.asarray(scores, dtype=float)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty [n_runs, n_tasks] matrix, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds NaN or infinite values")
    return array


def mean_std(values: object) -> str:
    """``values`` as ``"mean ± std"`` (3 decimals; the mean alone for one value), as the reports print them."""
    array = np.asarray(values, dtype=float).reshape(-1)
    return f"{array.mean():.3f} ± {array.std():.3f}" if len(array) > 1 else f"{array.mean():.3f}"


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of every score of the matrix: the mean of the middle 50 % after dropping the lowest
    and highest ``floor(n / 4)`` (as ``scipy.stats.trim_mean(scores, 0.25, axis=None)``)."""
    flat = np.sort(np.asarray(scores, dtype=float).reshape(-1))
    cut = int(0.25 * flat.size)
    return float(flat[cut : flat.size - cut].mean())


def mean(scores: np.ndarray) -> float:
    """Mean of every score of the matrix."""
    return float(np.mean(scores))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y): per task, the probability that a run of ``x`` scores above a run of ``y`` (ties count half,
    the Mann-Whitney U statistic over ``n_x * n_y``), averaged over the tasks; both ``[runs, tasks]``."""
    x, y = _matrix(x, "x"), _matrix(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must score the same tasks, got {x.shape[1]} and {y.shape[1]} columns")
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def stratified_resample(scores: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One stratified-bootstrap replicate: within each task (column), ``n_runs`` runs drawn with replacement."""
    n_runs, n_tasks = scores.shape
    rows = rng.integers(0, n_runs, size=(n_runs, n_tasks))
    return scores[rows, np.arange(n_tasks)]


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its percentile bootstrap confidence interval."""

    value: float
    low: float
    high: float

    def excludes(self, reference: float) -> bool:
        """Whether the interval lies entirely on one side of ``reference``."""
        return self.low > reference or self.high < reference

    def __str__(self) -> str:
        return f"{self.value:.3f} [{self.low:.3f}, {self.high:.3f}]"


def interval_estimate(
    statistic: Statistic,
    *matrices: np.ndarray,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """``statistic(*matrices)`` with a stratified-bootstrap ``confidence`` interval: every matrix is resampled
    on its own in each of ``reps`` replicates (independent groups of runs, as rliable does)."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps}")
    arrays = [_matrix(matrix) for matrix in matrices]
    rng = np.random.default_rng(seed)
    replicates = np.array([statistic(*(stratified_resample(a, rng) for a in arrays)) for _ in range(reps)])
    alpha = (1 - confidence) / 2
    low, high = np.quantile(replicates, [alpha, 1 - alpha])
    return Estimate(statistic(*arrays), float(low), float(high))


def paired_gain(adapted: np.ndarray, control: np.ndarray, **kwargs: object) -> Estimate:
    """Mean of the per-(run, task) differences ``adapted - control`` (both ``[runs, tasks]``, row ``i`` of
    ``control`` the control of run ``i``), with its stratified-bootstrap interval over the runs."""
    adapted, control = _matrix(adapted, "adapted"), _matrix(control, "control")
    if adapted.shape != control.shape:
        raise ValueError(f"adapted and control must have the same shape, got {adapted.shape} and {control.shape}")
    return interval_estimate(mean, adapted - control, **kwargs)  # type: ignore[arg-type]
