"""Returns, advantages and the per-task linear-feature baseline of the meta-RL literature.

All arrays are torch tensors laid out ``[rows, time]`` (one row per sub-env, time along the batch) unless said
otherwise; ``dones[r, t]`` marks that the episode ended with the step at ``t`` (terminated or truncated).
Nothing here is differentiable on purpose: advantages are constants for the policy gradient.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch as th


def discounted_returns(rewards: th.Tensor, dones: th.Tensor, gamma: float) -> th.Tensor:
    """Discounted reward-to-go inside each episode; an episode cut by the batch end is not bootstrapped."""
    rewards_np, not_done = _time_major(rewards), 1.0 - _time_major(dones).astype(np.float32)
    returns = np.zeros_like(rewards_np)
    running = np.zeros_like(rewards_np[0])
    for t in range(rewards_np.shape[0] - 1, -1, -1):
        running = rewards_np[t] + gamma * not_done[t] * running
        returns[t] = running
    return _from_time_major(returns, rewards)


def generalized_advantages(
    rewards: th.Tensor,
    values: th.Tensor,
    dones: th.Tensor,
    last_values: th.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[th.Tensor, th.Tensor]:
    """GAE(γ, λ) (Schulman et al. 2016) and the matching value targets ``advantages + values``.

    :param values: ``V(s_t)`` of the baseline (zeros for no baseline)
    :param last_values: ``[rows]``, ``V`` of the observation after the batch's last step (bootstrap)
    """
    rewards_np, values_np = _time_major(rewards), _time_major(values)
    not_done = 1.0 - _time_major(dones).astype(np.float32)
    advantages = np.zeros_like(rewards_np)
    next_values = last_values.detach().cpu().numpy()
    running = np.zeros_like(next_values)
    for t in range(rewards_np.shape[0] - 1, -1, -1):
        delta = rewards_np[t] + gamma * not_done[t] * next_values - values_np[t]
        running = delta + gamma * gae_lambda * not_done[t] * running
        advantages[t] = running
        next_values = values_np[t]
    advantages_tensor = _from_time_major(advantages, rewards)
    return advantages_tensor, advantages_tensor + values


# The two recursions above run over time in numpy, on time-major copies: a step's few float32 operations on
# [rows] arrays cost ~1 µs there against ~5 µs as torch calls, with the same operations in the same order (the
# same values; `tests/sb3_meta/test_baselines.py` checks them against the torch loops).
def _time_major(per_step: th.Tensor) -> np.ndarray:
    return np.ascontiguousarray(per_step.detach().cpu().numpy().T)


def _from_time_major(per_step: np.ndarray, like: th.Tensor) -> th.Tensor:
    return th.from_numpy(np.ascontiguousarray(per_step.T)).to(like.device)


def normalize_per_task(advantages: th.Tensor) -> th.Tensor:
    """Centre and scale each task's batch (``[n_tasks, batch]``) on its own, never across tasks."""
    mean = advantages.mean(dim=1, keepdim=True)
    std = advantages.std(dim=1, keepdim=True) if advantages.shape[1] > 1 else th.ones_like(mean)
    return (advantages - mean) / (std + 1e-8)


class LinearFeatureBaseline:
    """The linear-feature value baseline of Duan et al. (2016), as in MAML and ProMP, fitted per task.

    Features of a step: the flat observation clipped to ±10, its square (only for observations of at most
    ``max_squared_features`` entries: for the one-hot observations of grid worlds the square is the
    observation again), the time step within the episode ``t/100`` and its square and cube, and a constant.
    Observations with more than ``max_obs_features`` entries (images) contribute nothing: only the time
    features are used. Weights come from ridge regression, one solve per task, batched over tasks.

    :param reg_coeff: ridge coefficient (relative to the mean diagonal of the normal matrix)
    :param max_obs_features: above this observation size only the time features are used
    :param max_squared_features: above this observation size the squared observation is left out
    """

    #: solve through the ``[steps, steps]`` system when a batch has fewer steps than features (False: always the
    #: normal equations, the code before it; ``python -m sb3_meta.maml.benchmark --regimes baseline`` times both)
    kernel_form: ClassVar[bool] = True

    def __init__(self, reg_coeff: float = 1e-5, max_obs_features: int = 512, max_squared_features: int = 64) -> None:
        self.reg_coeff = reg_coeff
        self.max_obs_features = max_obs_features
        self.max_squared_features = max_squared_features

    def observation_features(self, flat_observations: th.Tensor) -> th.Tensor | None:
        """The observation's block of the features ``[..., p]`` (a function of the observation alone), or ``None``
        above ``max_obs_features``."""
        obs_dim = flat_observations.shape[-1]
        if obs_dim > self.max_obs_features:
            return None
        obs = flat_observations.float().clamp(-10.0, 10.0)
        return th.cat([obs, obs**2], dim=-1) if obs_dim <= self.max_squared_features else obs

    @staticmethod
    def time_features(time_steps: th.Tensor) -> th.Tensor:
        """The time block ``[..., 4]``: ``t/100``, its square and cube, a constant."""
        t = time_steps.float().unsqueeze(-1) / 100.0
        return th.cat([t, t**2, t**3, th.ones_like(t)], dim=-1)

    def features(self, flat_observations: th.Tensor, time_steps: th.Tensor) -> th.Tensor:
        """``[..., obs_dim]`` observations and ``[...]`` time steps → ``[..., n_features]`` (float32)."""
        observation, time = self.observation_features(flat_observations), self.time_features(time_steps)
        return time if observation is None else th.cat([observation, time], dim=-1)

    def fit(self, features: th.Tensor, returns: th.Tensor) -> th.Tensor:
        """Ridge weights ``[n_tasks, n_features]`` (float64) from ``[n_tasks, batch, n_features]`` features and
        ``[n_tasks, batch]`` returns.

        With at least as many steps as features, the normal equations ``(FᵀF + λI) w = Fᵀy`` are formed in float32
        and solved in float64. With fewer steps than features (a Krazy World batch of 128 steps has 193 features,
        a maze's 419), the same ridge solution comes from the ``[batch, batch]`` system:
        ``w = Fᵀ (FFᵀ + λI)⁻¹ y``, formed and solved in float64. That is 7x faster on a maze batch, and closer
        to the exact ridge weights: float32 normal equations of one-hot features, whose groups sum to the
        constant feature, are ill-conditioned (``tests/sb3_meta/test_baselines.py``).
        """
        if self.kernel_form and features.shape[1] < features.shape[2]:
            return self._fit_dual(features.double(), returns.double())
        gram = (features.transpose(1, 2) @ features).double()
        # Fᵀy as yᵀF: a row times the contiguous features (a batched matrix-vector product through the
        # transposed features took 8x as long)
        target = (returns.float().unsqueeze(1) @ features).transpose(1, 2).double()
        scale = gram.diagonal(dim1=1, dim2=2).mean(dim=1)
        return self._solve(gram, target, scale).squeeze(-1)

    def _fit_dual(self, features: th.Tensor, returns: th.Tensor) -> th.Tensor:
        kernel = features @ features.transpose(1, 2)
        scale = kernel.diagonal(dim1=1, dim2=2).sum(dim=1) / features.shape[2]  # mean diagonal of FᵀF
        dual = self._solve(kernel, returns.unsqueeze(-1), scale)
        return (features.transpose(1, 2) @ dual).squeeze(-1)

    def _solve(self, matrix: th.Tensor, target: th.Tensor, scale: th.Tensor) -> th.Tensor:
        """``(matrix + reg · scale · I)⁻¹ target``, per task, with ``reg`` raised tenfold (up to 6 times) while the
        factorisation fails or gives non-finite values; zeros if it never succeeds."""
        scale = scale.clamp(min=1.0).unsqueeze(-1)
        reg = self.reg_coeff
        # The regularised matrix is symmetric positive definite: Cholesky, which is also immune to a oneMKL
        # fault that breaks torch's batched LU solve after `torch.set_num_threads` changes (torch 2.13).
        for _ in range(6):
            regularised = matrix.clone()
            regularised.diagonal(dim1=1, dim2=2).add_(reg * scale)
            factor, info = th.linalg.cholesky_ex(regularised)
            if not bool(info.any()):
                solution = th.cholesky_solve(target, factor)
                if th.isfinite(solution).all():
                    return solution
            reg *= 10.0
        return th.zeros_like(target)

    @staticmethod
    def predict_grouped(
        row_features: th.Tensor, inverse: th.Tensor, time_features: th.Tensor, weights: th.Tensor
    ) -> th.Tensor:
        """:meth:`predict` on the features ``[row_features[inverse], time_features]`` without forming them, for a
        batch whose observations repeat: the observation block's part of each value is computed once per
        distinct row (in float64, as :meth:`predict`).

        :param row_features: ``[n_tasks, n_rows, p]``, :meth:`observation_features` of each task's distinct rows
        :param inverse: ``[n_tasks * batch]``, each entry's row in ``row_features`` flattened to ``[n_tasks * n_rows]``
        :param time_features: ``[n_tasks, batch, q]``, :meth:`time_features` of every entry
        """
        p = row_features.shape[-1]
        per_row = (row_features.double() @ weights[:, :p].unsqueeze(-1)).reshape(-1)
        per_time = (time_features.double() @ weights[:, p:].unsqueeze(-1)).squeeze(-1)
        return (per_row.index_select(0, inverse).reshape(per_time.shape) + per_time).float()

    @staticmethod
    def predict(features: th.Tensor, weights: th.Tensor) -> th.Tensor:
        """Values ``[n_tasks, batch]`` (float32)."""
        return (features.double() @ weights.unsqueeze(-1)).squeeze(-1).float()
