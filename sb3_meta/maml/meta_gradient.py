"""The meta-gradient estimator of the MAML family and what shares its machinery: adaptation and evaluation."""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_meta.common.evaluation import MetaEvalReport, heuristics_from_episode_stats
from sb3_meta.common.functional import (
    ActionDistribution,
    Parameters,
    PolicyOutputs,
    exploration_surrogate,
    inner_sgd_step,
    leave_one_out_mean,
    stack_for_tasks,
    task_batched_outputs,
)
from sb3_meta.common.threads import with_training_threads
from sb3_meta.maml.meta_env import MetaEnvMixin
from sb3_meta.maml.objective import AdvantageEstimator, MetaBatch, TaskBatch, policy_gradient_surrogate
from sb3_meta.maml.sampling import StepHook, TaskSampler


class MetaGradientMixin(MetaEnvMixin):
    """The inner update, the meta-objective (paper, Eq. 4) and the sampling around them; mixed into
    :class:`~sb3_meta.MAML`, whose constructor documents every attribute used here."""

    policy: ActorCriticPolicy
    device: th.device
    inner_steps: int
    inner_algo: str
    inner_lr: float
    inner_lrs: th.Tensor | None
    inner_max_grad_norm: float | None
    first_order: bool
    simple_sampling: bool
    meta_algo: str
    clip_range: float
    ent_coef: float
    vf_coef: float
    exploration_weight: float
    _adapted_names: list[str]
    _outputs: PolicyOutputs
    _distribution: ActionDistribution
    _advantages: AdvantageEstimator
    _sampler: TaskSampler
    _generator: th.Generator
    _eval_generator: th.Generator
    _timings: dict[str, float]

    # ---------------------------------------------------------------- the inner update and the meta-objective

    def _theta(self) -> tuple[Parameters, Parameters]:
        """θ split into the parameters the inner update moves and the others (live tensors)."""
        named = dict(self.policy.named_parameters())
        adapted: Parameters = {name: named[name] for name in self._adapted_names}
        return adapted, {name: p for name, p in named.items() if name not in adapted}

    def _inner_step(
        self, params: Parameters, shared: Parameters, batch: TaskBatch, first_order: bool
    ) -> tuple[Parameters, dict[str, th.Tensor]]:
        """θ_{k+1} = θ_k + α ∇_θk surrogate_inner(θ_k; D_k), for every task at once."""
        outputs = task_batched_outputs(self._outputs, params, shared, batch.observations)
        log_probs = self._distribution.log_prob(outputs, batch.actions)
        surrogate, _ = policy_gradient_surrogate(log_probs, batch, self.inner_algo, self.clip_range)
        lrs = self.inner_lrs if self.inner_lrs is not None else self.inner_lr
        new_params, _ = inner_sgd_step(params, -surrogate, lrs, self.inner_max_grad_norm, first_order)
        return new_params, {"log_probs": log_probs, "loss": -surrogate.mean(), **outputs}

    def _meta_objective(self, data: MetaBatch) -> tuple[th.Tensor, dict[str, float]]:
        """The meta loss whose negative gradient in θ is the meta-gradient estimate."""
        theta, shared = self._theta()
        params = stack_for_tasks(theta, len(data.tasks))
        start = time.perf_counter()
        exploration_log_probs, value_errors, inner_losses = [], [], []
        for k in range(self.inner_steps):
            batch = data.pre_update[0 if self.simple_sampling else k]
            params, inner = self._inner_step(params, shared, batch, self.first_order)
            inner_losses.append(inner["loss"].item())
            if not self.simple_sampling or k == 0:
                # log π_{θ_k(θ)}(ā) of the batch that θ_k sampled, still a function of θ through θ_k
                exploration_log_probs.append(inner["log_probs"])
            if "value" in inner:
                value_errors.append((inner["value"] - batch.returns).pow(2).mean())
        self._timings["inner_update"] += time.perf_counter() - start
        post = data.post_update
        outputs = task_batched_outputs(self._outputs, params, shared, post.observations)
        log_probs = self._distribution.log_prob(outputs, post.actions)
        # The MAML term (Eq. 4, left): the policy gradient at θ′ = U(θ, τ̄), differentiated through U.
        surrogate, clip_fraction = policy_gradient_surrogate(log_probs, post, self.meta_algo, self.clip_range)
        entropy = self._distribution.entropy(outputs).mean()
        loss = -surrogate.mean() - self.ent_coef * entropy
        logs = {"meta_loss": -surrogate.mean().item(), "entropy": entropy.item(), "clip_fraction": clip_fraction.item()}
        logs["inner_loss"] = float(np.mean(inner_losses))
        if "value" in outputs:
            value_errors.append((outputs["value"] - post.returns).pow(2).mean())
            value_loss = th.stack(value_errors).mean()
            loss = loss + self.vf_coef * value_loss
            logs["value_loss"] = value_loss.item()
        if self.exploration_weight != 0:
            # The E-MAML term (Eq. 4, right): λ (R̂_post − b) Σ_{τ̄ ∈ D_pre} ∇θ log π_θ(τ̄). R̂_post is the task's
            # post-update reward per step: the outer surrogate above is a mean over steps, so this keeps the
            # two terms of Eq. 4 (whose MAML term is per trajectory) in their relative weight.
            post_returns = post.rollout.reward_per_step()
            exploration = exploration_surrogate(exploration_log_probs, post_returns)
            loss = loss - self.exploration_weight * exploration
            logs["exploration_term"] = self.exploration_weight * exploration.item()
            # the size of the term's per-task weight |R̂_post − b| (its value above averages out across tasks)
            logs["exploration_weight_abs"] = (post_returns - leave_one_out_mean(post_returns)).abs().mean().item()
        return loss, logs

    # ---------------------------------------------------------------------------------------- sampling

    def _adapt_on(
        self,
        venv: Any,
        tasks: list[Any],
        inner_steps: int,
        generator: th.Generator,
        on_step: StepHook | None = None,
    ) -> tuple[list[TaskBatch], Parameters] | None:
        """Pre-update batches and the (detached) adapted parameters of ``tasks``; ``None`` if a callback stopped."""
        theta, shared = self._theta()
        theta = {name: p.detach().requires_grad_(True) for name, p in theta.items()}
        shared = {name: p.detach() for name, p in shared.items()}
        batches: list[TaskBatch] = []
        params: Parameters | None = None
        n_batches = 1 if self.simple_sampling else inner_steps
        for k in range(inner_steps):
            if k < n_batches:
                start = time.perf_counter()
                rollout = self._sampler.collect(venv, tasks, params, shared, generator, on_step=on_step)
                self._timings["sampling"] += time.perf_counter() - start
                if rollout is None:
                    return None
                batches.append(self._advantages(rollout))
            start = time.perf_counter()
            with th.enable_grad():
                current = stack_for_tasks(theta, len(tasks)) if params is None else params
                new_params, _ = self._inner_step(current, shared, batches[min(k, n_batches - 1)], first_order=True)
            params = {name: p.detach().requires_grad_(True) for name, p in new_params.items()}
            self._timings["inner_update"] += time.perf_counter() - start
        assert params is not None
        return batches, {name: p.detach() for name, p in params.items()}

    def _collect_meta_batch(
        self,
        venv: Any,
        tasks: list[Any],
        inner_steps: int,
        generator: th.Generator,
        on_step: StepHook | None = None,
        deterministic: bool = False,
    ) -> MetaBatch | None:
        adapted = self._adapt_on(venv, tasks, inner_steps, generator, on_step)
        if adapted is None:
            return None
        pre_batches, params = adapted
        start = time.perf_counter()
        shared = {name: p.detach() for name, p in self._theta()[1].items()}
        post = self._sampler.collect(venv, tasks, params, shared, generator, deterministic, on_step)
        self._timings["sampling"] += time.perf_counter() - start
        if post is None:
            return None
        post_batch = self._advantages(post, fit_on=[batch.rollout for batch in pre_batches])
        return MetaBatch(tasks=tasks, pre_update=pre_batches, post_update=post_batch)

    def _sample_training_tasks(self) -> list[Any]:
        venv = self._require_env()
        if self._last_obs is None:  # apply the pending seeds before the first task draw
            self._last_obs = venv.reset()  # type: ignore[assignment]
        return list(venv.env_method("sample_tasks", self.n_tasks, indices=[0])[0])

    # -------------------------------------------------------------------------------------- public API

    @with_training_threads
    def estimate_meta_gradient(self) -> th.Tensor:
        """One meta-gradient estimate at the current θ, from a fresh meta-batch, without stepping.

        :return: the ascent direction on J, flat over ``self.policy.parameters()`` (zeros where a parameter gets
            no gradient): −∇θ of the meta loss, so it also carries the entropy bonus (``ent_coef``) and, with
            ``baseline="critic"``, the critic's descent direction; the learned inner step sizes, if any, are not
            included. The first epoch of ``learn()``'s meta-update follows exactly this estimate.
        """
        data = self._collect_meta_batch(
            self._require_env(), self._sample_training_tasks(), self.inner_steps, self._generator
        )
        assert data is not None
        loss, _ = self._meta_objective(data)
        params = list(self.policy.parameters())
        grads = th.autograd.grad(loss, params, allow_unused=True, materialize_grads=True)
        return -th.cat([g.reshape(-1) for g in grads]).detach()

    @with_training_threads
    def adapt(self, task: Any, seed: int | None = None) -> ActorCriticPolicy:
        """Run the inner update on ``task`` (fresh pre-update sampling, ``inner_steps`` steps).

        :param seed: seeds the pre-update sampling (actions and env resets) for a reproducible adaptation
        :return: a copy of the policy with the adapted parameters; it has SB3's ``predict``
        """
        generator = self._generator if seed is None else th.Generator(device=self.device).manual_seed(seed)
        venv, tasks = self._env_for_tasks([task])[0]
        if seed is not None:
            venv.seed(seed)
        adapted = self._adapt_on(venv, tasks, self.inner_steps, generator)
        assert adapted is not None
        policy = copy.deepcopy(self.policy)
        with th.no_grad():
            for name, parameter in policy.named_parameters():
                if name in adapted[1]:
                    parameter.copy_(adapted[1][name][0])
        policy.set_training_mode(False)
        return policy

    @with_training_threads
    def _evaluate_meta_policy(self, tasks: list[Any], deterministic: bool = False) -> MetaEvalReport:
        """The paper's test protocol (Appendix C): per task one inner step from fresh pre-update samples, then a
        post-update batch; returns are mean episode returns, heuristics from the post-update episodes."""
        pre, post, stats = [], [], []
        for venv, chunk in self._env_for_tasks(tasks):
            data = self._collect_meta_batch(venv, chunk, 1, self._eval_generator, deterministic=deterministic)
            assert data is not None
            pre.append(data.pre_update[0].rollout.mean_episode_returns())
            post.append(data.post_update.rollout.mean_episode_returns())
            stats.extend(data.post_update.rollout.episode_stats)
        n = len(tasks)
        return MetaEvalReport(
            pre_update_returns=np.concatenate(pre)[:n],
            post_update_returns=np.concatenate(post)[:n],
            heuristics={key: value[:n] for key, value in heuristics_from_episode_stats(stats[:n]).items()},
        )
