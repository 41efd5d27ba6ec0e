"""The pieces of E-MAML's term (the right term of the paper's Eq. 4) and of its diagnostics, as plain functions
of per-task tensors: the score-function surrogate with its baselines, the DiCE and LVC forms, the paper's
trajectory count for λ = 1/T and the signal-to-noise ratio of per-task gradient contributions.
:class:`~sb3_meta.EMAML` combines them in its ``_exploration_term`` hook."""

from __future__ import annotations

from collections.abc import Sequence

import torch as th


def leave_one_out_mean(values: th.Tensor) -> th.Tensor:
    """For each entry, the mean of the *other* entries (0 when there is a single entry)."""
    n = values.shape[0]
    if n < 2:
        return th.zeros_like(values)
    return (values.sum() - values) / (n - 1)


def twin_values(values: th.Tensor) -> th.Tensor:
    """For tasks laid out in twins ``[a, a, b, b, ...]``, each entry's twin's value (entry ``i ^ 1``)."""
    if values.shape[0] % 2:
        raise ValueError(f"twin_values needs an even number of entries, got {values.shape[0]}")
    return values.reshape(-1, 2, *values.shape[1:]).flip(1).reshape(values.shape)


def magic_box(x: th.Tensor) -> th.Tensor:
    """DiCE's 𝕄(x) = exp(x − ⊥x) (Foerster et al. 2018): 1 in value, ∇𝕄(x) = 𝕄(x) ∇x at every order."""
    return th.exp(x - x.detach())


def batch_log_probs(pre_update_log_probs: Sequence[th.Tensor]) -> th.Tensor:
    """``[n_tasks]``: Σ_k Σ_{t ∈ D_k} log π_{θ_k(θ)}(ā_t | s̄_t), log P_θ(D) up to terms free of θ.

    The sum runs over the *whole* batch of every inner step, because the inner update depends on the whole
    batch (a mean would rescale λ by the batch size).
    """
    return sum(log_probs.sum(dim=1) for log_probs in pre_update_log_probs)  # type: ignore[return-value]


def task_exploration_surrogates(
    pre_update_log_probs: Sequence[th.Tensor], post_update_returns: th.Tensor, baselines: th.Tensor | None = None
) -> th.Tensor:
    """Per task, the E-MAML term of the paper's Eq. 4 as a surrogate whose gradient is the term (for λ = 1):
    ``[n_tasks]`` of (R̂_post − b) · log P_θ(D) (:func:`batch_log_probs`).

    :param pre_update_log_probs: one ``[n_tasks, batch]`` tensor per pre-update batch D_k, each under the
        parameters θ_k(θ) that sampled it, differentiable in θ
    :param post_update_returns: ``[n_tasks]``, the task's post-update return R̂_post; detached here
    :param baselines: ``[n_tasks]`` baselines b, each independent of its own task's pre-update samples (so that
        E[b ∇ log P_θ(D)] = 0); ``None``: the leave-one-out mean of the other tasks' R̂_post
    """
    returns = post_update_returns.detach()
    b = leave_one_out_mean(returns) if baselines is None else baselines.detach()
    return (returns - b) * batch_log_probs(pre_update_log_probs)


def exploration_surrogate(
    pre_update_log_probs: Sequence[th.Tensor], post_update_returns: th.Tensor, baselines: th.Tensor | None = None
) -> th.Tensor:
    """The mean over tasks of :func:`task_exploration_surrogates`: a scalar to *maximise*."""
    return task_exploration_surrogates(pre_update_log_probs, post_update_returns, baselines).mean()


def dice_exploration_surrogates(
    pre_update_log_probs: Sequence[th.Tensor],
    post_update_returns: th.Tensor,
    baselines: th.Tensor,
    post_update_surrogates: th.Tensor,
    weight: float,
) -> th.Tensor:
    """Per task, what turns the MAML surrogate S into the DiCE objective of the meta-batch, ``[n_tasks]``:

        𝕄(λ log P_θ(D)) · (R̂_post + S − ⊥S) + (1 − 𝕄(λ log P_θ(D))) · b − S

    The first two terms are DiCE (Foerster et al. 2018) with the baseline of Mao et al. (2019): the pre-update
    sampling enters through the magic box 𝕄, the post-update batch through S, whose value is replaced by
    R̂_post. The gradient of S plus this is ∇S + λ (R̂_post − b) ∇ log P_θ(D): at first order DiCE *is* the
    score-function term; its derivatives of higher order carry the products of the two factors' derivatives.

    :param post_update_surrogates: ``[n_tasks]``, the MAML surrogate S of each task (a function of θ)
    :param weight: λ, inside the magic box
    """
    box = magic_box(weight * batch_log_probs(pre_update_log_probs))
    surrogates = post_update_surrogates
    value = post_update_returns.detach() + surrogates - surrogates.detach()
    return box * value + (1.0 - box) * baselines.detach() - surrogates


def lvc_correction(log_probs: th.Tensor, advantages: th.Tensor) -> th.Tensor:
    """``[n_tasks]``: mean over the batch of (r − 1 − log r) · Â with r = π_θ / ⊥π_θ.

    Zero in value and in gradient at every θ, its Hessian is mean ∇log π ∇log π^T · Â: added to the VPG
    inner surrogate mean log π · Â it gives ProMP's LVC surrogate mean r · Â (Rothfuss et al. 2019, Eq. 9),
    whose Hessian is mean (∇² log π + ∇log π ∇log π^T) · Â, with the same inner step U.
    """
    log_ratio = log_probs - log_probs.detach()
    return ((th.exp(log_ratio) - 1.0 - log_ratio) * advantages).mean(dim=1)


def pre_update_trajectories(dones: th.Tensor, n_tasks: int) -> th.Tensor:
    """``[n_tasks]``: trajectories in each task's batch, an episode cut by the batch's end counting as one.

    :param dones: ``[n_envs, steps_per_env]`` episode ends, task-major rows (``envs_per_task`` rows a task)
    """
    per_env = 1 + dones[:, :-1].float().sum(dim=1)
    return per_env.reshape(n_tasks, -1).sum(dim=1)


def signal_to_noise(contributions: th.Tensor) -> float:
    """SNR of the mean of ``[n, d]`` independent vector contributions: ‖E ḡ‖ in units of ḡ's standard error.

    ‖E ḡ‖² is estimated without bias by ‖ḡ‖² − tr Σ̂ / n (Σ̂ the sample covariance), clipped at 0, and the
    standard error is √(tr Σ̂ / n): 0 means the mean is indistinguishable from noise, 1 that its signal is as
    large as its noise. ``nan`` with fewer than two contributions or no spread.
    """
    n = contributions.shape[0]
    if n < 2:
        return float("nan")
    mean = contributions.mean(dim=0)
    # tr Σ̂ as one sum of squares (a column-wise var over [n, d] is ~8x slower at d ≈ 16k, n = 32)
    noise = (contributions - mean).pow(2).sum() / ((n - 1) * n)
    if not noise > 0:
        return float("nan")
    signal = th.clamp(mean.pow(2).sum() - noise, min=0.0)
    return float(th.sqrt(signal / noise))
