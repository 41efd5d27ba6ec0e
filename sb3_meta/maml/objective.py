"""Task batches with their advantages, and the policy-gradient surrogates of the inner and outer losses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs

from sb3_meta.common.baselines import (
    LinearFeatureBaseline,
    discounted_returns,
    generalized_advantages,
    normalize_per_task,
)
from sb3_meta.common.functional import Observation, Parameters
from sb3_meta.maml.sampling import Rollout

BASELINES = ("none", "linear", "critic")
POLICY_GRADIENT_ALGOS = ("vpg", "ppo")


@dataclass
class TaskBatch:
    """One sampled batch per task, ``[n_tasks, n_steps, ...]``, ready for a policy-gradient loss.

    ``advantages`` are constants (computed without gradient); ``returns`` are the value targets of a critic;
    ``log_probs`` are the log-probabilities at sampling time (the PPO ratios' denominators).
    """

    observations: Observation
    actions: th.Tensor
    log_probs: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    rollout: Rollout


@dataclass
class InnerChain:
    """The differentiable inner update θ → θ′ of a meta-batch, computed once at the θ that sampled it.

    ``start`` is θ stacked per task (the gradient in it is each task's contribution), ``params`` θ′ per task,
    ``log_probs`` log π_{θ_k(θ)}(ā) of every pre-update batch, ``value_errors`` the critic's squared errors,
    ``inner_losses`` the inner losses, ``weight`` the λ it was built with. ``versions`` (of the trainable tensors)
    and ``training`` (the policy's mode) say at which θ it was built: it stands for a recomputation only there.
    """

    start: Parameters
    shared: Parameters
    weight: float
    params: Parameters
    log_probs: list[th.Tensor]
    value_errors: list[th.Tensor]
    inner_losses: list[float]
    versions: list[int]
    training: bool


@dataclass
class MetaBatch:
    """A meta-iteration's data: the tasks, the pre-update batch of every inner step, the post-update batch.

    ``inner_chain``: the inner update built while sampling (the post-update batch was sampled under its θ′),
    which the first meta-objective on this batch uses instead of recomputing it; ``None`` otherwise.
    """

    tasks: list[Any]
    pre_update: list[TaskBatch]
    post_update: TaskBatch
    inner_chain: InnerChain | None = None


def flat_features(observations: Observation, observation_space: spaces.Space) -> th.Tensor:
    """``[n_tasks, n_steps, ...]`` observations → ``[n_tasks, n_steps, d]`` floats, preprocessed as SB3 does."""
    if isinstance(observations, dict):
        sub_spaces = cast(spaces.Dict, observation_space).spaces
        return th.cat([flat_features(observations[key], sub_spaces[key]) for key in observations], dim=-1)
    n_tasks, n_steps = observations.shape[:2]
    flat = preprocess_obs(observations.reshape(n_tasks * n_steps, *observations.shape[2:]), observation_space)
    return cast(th.Tensor, flat).reshape(n_tasks, n_steps, -1)


class AdvantageEstimator:
    """Turns a :class:`Rollout` into a :class:`TaskBatch`: GAE(γ, λ) over the chosen baseline, optionally
    normalised per task batch.

    - ``"none"``: V = 0, so the advantage is the (γλ-discounted) reward-to-go.
    - ``"linear"``: :class:`~sb3_meta.common.baselines.LinearFeatureBaseline` fitted per task. A pre-update
      batch is fitted on itself (any function of the batch is a valid inner update U, so this biases nothing
      in ∇J); the post-update batch uses the fit on the task's *pre-update* batches, which are independent of
      the post-update samples given θ′, so the MAML term stays unbiased (an in-sample fit would bias it).
    - ``"critic"``: the policy's value head, evaluated at sampling time under the sampling parameters.
    """

    def __init__(
        self,
        baseline: str,
        gamma: float,
        gae_lambda: float,
        normalize_advantage: bool,
        observation_space: spaces.Space,
    ) -> None:
        self.baseline = baseline
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.normalize_advantage = normalize_advantage
        self.observation_space = observation_space
        self.linear = LinearFeatureBaseline()

    def _linear_features(self, rollout: Rollout) -> th.Tensor:
        flat = flat_features(rollout.observations, self.observation_space)
        return self.linear.features(flat, rollout.rows_to_tasks(rollout.time_steps))

    def _linear_targets(self, rollout: Rollout) -> th.Tensor:
        return rollout.rows_to_tasks(discounted_returns(rollout.rewards, rollout.dones, self.gamma))

    def _linear_values(self, rollout: Rollout, sources: list[Rollout]) -> tuple[th.Tensor, th.Tensor]:
        """The linear baseline's values of ``rollout`` ``[n_tasks, n_steps]`` and its weights, fitted on ``sources``
        (or their cached weights). With cached weights and repeating observations
        (:meth:`~sb3_meta.maml.sampling.Rollout.unique_observations`) the observation block of the features is
        taken over the distinct rows only (``predict_grouped``); the fit always uses the full features."""
        cached = sources[0].baseline_weights if len(sources) == 1 else None
        unique = rollout.unique_observations() if cached is not None else None
        if cached is not None and unique is not None:
            flat = flat_features(unique.observations, self.observation_space)
            row_features = self.linear.observation_features(flat)
            if row_features is not None:
                time_features = self.linear.time_features(rollout.rows_to_tasks(rollout.time_steps))
                return self.linear.predict_grouped(row_features, unique.inverse, time_features, cached), cached
        features = self._linear_features(rollout)
        if cached is not None:
            weights = cached
        else:
            parts = [features if source is rollout else self._linear_features(source) for source in sources]
            targets = [self._linear_targets(source) for source in sources]
            weights = self.linear.fit(
                parts[0] if len(parts) == 1 else th.cat(parts, dim=1),
                targets[0] if len(targets) == 1 else th.cat(targets, dim=1),
            )
        return self.linear.predict(features, weights), weights

    def __call__(self, rollout: Rollout, fit_on: list[Rollout] | None = None) -> TaskBatch:
        """:param fit_on: for the linear baseline, the rollouts to fit on (``None``: the rollout itself)"""
        rows = rollout.rewards.shape
        if self.baseline == "critic" and rollout.values is not None and rollout.last_values is not None:
            values, last_values = rollout.values, rollout.last_values
        elif self.baseline == "linear":
            values, weights = self._linear_values(rollout, [rollout] if fit_on is None else fit_on)
            values = values.reshape(rows)
            if fit_on is None:
                rollout.baseline_weights = weights
            last_values = th.zeros_like(values[:, 0])  # a batch end is a cut, not bootstrapped
        else:
            values = th.zeros(rows, device=rollout.rewards.device)
            last_values = values[:, 0]
        advantages, returns = generalized_advantages(
            rollout.rewards, values, rollout.dones, last_values, self.gamma, self.gae_lambda
        )
        task_advantages = rollout.rows_to_tasks(advantages)
        if self.normalize_advantage:
            task_advantages = normalize_per_task(task_advantages)
        return TaskBatch(
            observations=rollout.observations,
            actions=rollout.actions,
            log_probs=rollout.log_probs,
            advantages=task_advantages,
            returns=rollout.rows_to_tasks(returns),
            rollout=rollout,
        )


class FirstEpisodeAdvantages:
    """The advantage estimator of ``pre_update_episodes``: a pre-update batch keeps the advantages of each
    sub-env's first episode only (zero elsewhere, so the inner loss sees exactly ``envs_per_task`` trajectories
    per task), normalised over those steps; a post-update batch (``fit_on`` given) is left whole.

    :param estimator: the :class:`~sb3_meta.maml.objective.AdvantageEstimator`, built without normalisation
    :param normalize: normalise advantages per task (over the kept steps of a pre-update batch)
    :param envs_per_task: sub-envs per task
    """

    def __init__(self, estimator: AdvantageEstimator, normalize: bool, envs_per_task: int) -> None:
        self.estimator = estimator
        self.normalize = normalize
        self.envs_per_task = envs_per_task

    def __call__(self, rollout: Rollout, fit_on: list[Rollout] | None = None) -> TaskBatch:
        batch = self.estimator(rollout, fit_on)
        if fit_on is not None:
            if self.normalize:
                batch.advantages = normalize_per_task(batch.advantages)
            return batch
        dones = rollout.dones.float()
        first = rollout.rows_to_tasks((th.cumsum(dones, dim=1) - dones) == 0).to(batch.advantages.dtype)
        advantages = batch.advantages * first
        if self.normalize:
            count = first.sum(dim=1, keepdim=True)
            mean = advantages.sum(dim=1, keepdim=True) / count
            variance = ((advantages - mean) * first).pow(2).sum(dim=1, keepdim=True) / (count - 1).clamp(min=1)
            advantages = (advantages - mean) / (variance.sqrt() + 1e-8) * first
        batch.advantages = advantages
        return batch


def policy_gradient_surrogate(
    log_probs: th.Tensor, batch: TaskBatch, algo: str, clip_range: float
) -> tuple[th.Tensor, th.Tensor]:
    """Per-task surrogate to maximise, ``[n_tasks]``, and the fraction of clipped ratios.

    - ``"vpg"``: mean over the batch of log π · Â (its gradient is the policy gradient).
    - ``"ppo"``: mean of min(r Â, clip(r, 1 ± ε) Â), r = π / π_sampling (Schulman et al. 2017, Eq. 7); at the
      sampling parameters its gradient equals VPG's.
    """
    advantages = batch.advantages
    if algo == "vpg":
        return (log_probs * advantages).mean(dim=1), th.zeros(())
    ratio = th.exp(log_probs - batch.log_probs)
    clipped = th.clamp(ratio, 1.0 - clip_range, 1.0 + clip_range)
    surrogate = th.min(ratio * advantages, clipped * advantages).mean(dim=1)
    clip_fraction = ((ratio - 1.0).abs() > clip_range).float().mean()
    return surrogate, clip_fraction
