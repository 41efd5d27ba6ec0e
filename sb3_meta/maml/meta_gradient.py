"""The meta-gradient estimator of the MAML family and what shares its machinery: adaptation and evaluation."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_meta.common.evaluation import MetaEvalReport, heuristics_from_episode_stats
from sb3_meta.common.functional import (
    ActionDistribution,
    Parameters,
    PolicyOutputs,
    UniqueRows,
    inner_sgd_step,
    stack_for_tasks,
    task_batched_outputs,
)
from sb3_meta.common.threads import with_training_threads
from sb3_meta.common.timing import SectionTimer
from sb3_meta.maml.meta_env import MetaEnvMixin
from sb3_meta.maml.objective import (
    AdvantageEstimator,
    InnerChain,
    MetaBatch,
    TaskBatch,
    policy_gradient_surrogate,
)
from sb3_meta.maml.sampling import Rollout, StepHook, TaskSampler


def _unique(batch: TaskBatch) -> UniqueRows | None:
    """The batch's observations without per-task duplicates, where its rollout has them (computed once)."""
    return batch.rollout.unique_observations() if batch.observations is batch.rollout.observations else None


@dataclass
class MetaTerms:
    """What the meta-objective has computed when it asks for the exploration term."""

    data: MetaBatch
    #: λ of this meta-batch
    exploration_weight: float
    #: θ stacked per task, ``[n_tasks, *shape]``: the gradient in these is each task's contribution
    start: Parameters
    shared: Parameters
    #: log π_{θ_k(θ)}(ā) ``[n_tasks, batch]`` of every pre-update batch, under the θ_k that sampled it
    pre_update_log_probs: list[th.Tensor]
    #: the MAML term's per-task surrogate ``[n_tasks]``
    maml_surrogates: th.Tensor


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
    _adapted_names: list[str]
    _outputs: PolicyOutputs
    _distribution: ActionDistribution
    _advantages: AdvantageEstimator
    _sampler: TaskSampler
    _generator: th.Generator
    _eval_generator: th.Generator
    _timer: SectionTimer
    #: build the inner chain while sampling for the meta-objective to reuse (:meth:`_adapt_on`); off where a
    #: subclass's hooks must see the chain computed inside the objective (ProMP records its KL reference there)
    _reuses_inner_chain: ClassVar[bool] = True

    # ---------------------------------------------------------------- the inner update and the meta-objective

    def _theta(self) -> tuple[Parameters, Parameters]:
        """θ split into the parameters the inner update moves and the others (live tensors)."""
        named = dict(self.policy.named_parameters())
        adapted: Parameters = {name: named[name] for name in self._adapted_names}
        return adapted, {name: p for name, p in named.items() if name not in adapted}

    def _inner_step(
        self,
        params: Parameters,
        shared: Parameters,
        batch: TaskBatch,
        first_order: bool,
        exploration_weight: float = 0.0,
    ) -> tuple[Parameters, dict[str, th.Tensor]]:
        """θ_{k+1} = θ_k + α ∇_θk surrogate_inner(θ_k; D_k), for every task at once."""
        outputs = task_batched_outputs(self._outputs, params, shared, batch.observations, _unique(batch))
        log_probs = self._distribution.log_prob(outputs, batch.actions)
        surrogate = self._inner_surrogate(log_probs, batch, exploration_weight)
        lrs = self.inner_lrs if self.inner_lrs is not None else float(self.inner_lr)
        new_params, _ = inner_sgd_step(params, -surrogate, lrs, self.inner_max_grad_norm, first_order)
        return new_params, {"log_probs": log_probs, "loss": -surrogate.mean(), **outputs}

    def _inner_surrogate(self, log_probs: th.Tensor, batch: TaskBatch, exploration_weight: float) -> th.Tensor:
        """Per-task inner surrogate to maximise, ``[n_tasks]``; a hook (E-MAML's LVC estimator changes it)."""
        return policy_gradient_surrogate(log_probs, batch, self.inner_algo, self.clip_range)[0]

    def _adapted_chain(
        self, start: Parameters, shared: Parameters, pre_update: list[TaskBatch], exploration_weight: float
    ) -> tuple[Parameters, list[th.Tensor], list[th.Tensor], list[float]]:
        """The differentiable inner update from the per-task parameters ``start`` (a function of θ).

        :return: θ′ per task; log π_{θ_k(θ)}(ā) of every pre-update batch under the θ_k that sampled it (still
            functions of θ through θ_k); the critic's squared errors; the inner losses
        """
        params = start
        log_probs, value_errors, inner_losses = [], [], []
        for k in range(self.inner_steps):
            batch = pre_update[0 if self.simple_sampling else k]
            params, inner = self._inner_step(params, shared, batch, self.first_order, exploration_weight)
            inner_losses.append(inner["loss"].item())
            if not self.simple_sampling or k == 0:
                log_probs.append(inner["log_probs"])
            if "value" in inner:
                value_errors.append((inner["value"] - batch.returns).pow(2).mean())
        return params, log_probs, value_errors, inner_losses

    def _post_update_surrogate(
        self, params: Parameters, shared: Parameters, post: TaskBatch
    ) -> tuple[th.Tensor, dict[str, th.Tensor], th.Tensor]:
        """The MAML term (Eq. 4, left) as a per-task surrogate ``[n_tasks]``: the policy gradient at
        θ′ = U(θ, τ̄), differentiated through U; with the policy outputs and the clip fraction."""
        outputs = task_batched_outputs(self._outputs, params, shared, post.observations, _unique(post))
        log_probs = self._distribution.log_prob(outputs, post.actions)
        surrogate, clip_fraction = policy_gradient_surrogate(log_probs, post, self.meta_algo, self.clip_range)
        return surrogate, outputs, clip_fraction

    def _exploration_weight_of(self, pre_update: list[TaskBatch]) -> float:
        """λ for the meta-batch of these pre-update batches; a hook (0 in MAML)."""
        return 0.0

    def _exploration_term(self, terms: MetaTerms, diagnostics: bool, logs: dict[str, float]) -> th.Tensor:
        """What the exploration term adds to the per-task meta surrogate, ``[n_tasks]``, its logs written into
        ``logs`` (some may arrive with the loss's backward pass); a hook, zero in MAML (:class:`~sb3_meta.EMAML`
        puts the right term of Eq. 4 here)."""
        return th.zeros_like(terms.maml_surrogates)

    def _meta_objective(self, data: MetaBatch, diagnostics: bool = True) -> tuple[th.Tensor, dict[str, float]]:
        """The meta loss whose negative gradient in θ is the meta-gradient estimate.

        :param diagnostics: also log the gradient statistics of the exploration term (E-MAML: they enter the
            returned logs when the loss is backpropagated)
        """
        chain = self._take_inner_chain(data)
        if chain is None:
            with self._timer.section("inner_update"):
                chain = self._inner_chain_at_theta(data.pre_update, len(data.tasks))
        start, shared, weight, params = chain.start, chain.shared, chain.weight, chain.params
        pre_log_probs, value_errors, inner_losses = chain.log_probs, chain.value_errors, chain.inner_losses
        post = data.post_update
        surrogates, outputs, clip_fraction = self._post_update_surrogate(params, shared, post)
        entropy = self._distribution.entropy(outputs).mean()
        logs = {"meta_loss": -surrogates.mean().item(), "entropy": entropy.item()}
        logs["clip_fraction"] = clip_fraction.item()
        logs["inner_loss"] = float(np.mean(inner_losses))
        terms = MetaTerms(data, weight, start, shared, pre_log_probs, surrogates)
        exploration = self._exploration_term(terms, diagnostics, logs)
        loss = -(surrogates + exploration).mean() - self.ent_coef * entropy
        if "value" in outputs:
            value_errors.append((outputs["value"] - post.returns).pow(2).mean())
            value_loss = th.stack(value_errors).mean()
            loss = loss + self.vf_coef * value_loss
            logs["value_loss"] = value_loss.item()
        return loss, logs

    def _inner_chain_at_theta(self, pre_update: list[TaskBatch], n_tasks: int) -> InnerChain:
        """The differentiable inner update from the current θ on ``pre_update``."""
        theta, shared = self._theta()
        start = stack_for_tasks(theta, n_tasks)
        weight = self._exploration_weight_of(pre_update)
        with th.enable_grad():
            params, log_probs, value_errors, inner_losses = self._adapted_chain(start, shared, pre_update, weight)
        versions = self._trainable_versions()
        return InnerChain(
            start, shared, weight, params, log_probs, value_errors, inner_losses, versions, self.policy.training
        )

    def _trainable_versions(self) -> list[int]:
        """The in-place version counters of every tensor the meta-update trains (they change when it steps)."""
        return [p._version for group in self.policy.optimizer.param_groups for p in group["params"]]

    def _take_inner_chain(self, data: MetaBatch) -> InnerChain | None:
        """The meta-batch's inner chain built while sampling, once (its graph is freed by the backward pass), if
        θ, the policy's mode and λ are still those it was built at; else ``None``, to be recomputed."""
        chain, data.inner_chain = data.inner_chain, None
        if chain is None or chain.versions != self._trainable_versions() or chain.training != self.policy.training:
            return None
        return chain if chain.weight == self._exploration_weight_of(data.pre_update) else None

    # ---------------------------------------------------------------------------------------- sampling

    def _adapt_on(
        self,
        venv: Any,
        tasks: list[Any],
        inner_steps: int,
        generator: th.Generator,
        on_step: StepHook | None = None,
        keep_chain: bool = False,
    ) -> tuple[list[TaskBatch], Parameters, InnerChain | None] | None:
        """Pre-update batches, the (detached) adapted parameters of ``tasks`` and, with ``keep_chain`` where the
        meta-objective can reuse it, the differentiable inner chain that gave them; ``None`` if a callback
        stopped.

        With a single pre-update batch (``inner_steps=1`` or ``simple_sampling``), ``keep_chain`` builds the
        meta-objective's inner update at θ right away and samples the post-update batch under its θ′ (the same
        values as the first-order step below), so that the first meta epoch does not compute it a second time.
        """
        single_batch = self.simple_sampling or inner_steps == 1
        if keep_chain and self._reuses_inner_chain and inner_steps == self.inner_steps and single_batch:
            return self._adapt_keeping_chain(venv, tasks, generator, on_step)
        theta, shared = self._theta()
        theta = {name: p.detach().requires_grad_(True) for name, p in theta.items()}
        shared = {name: p.detach() for name, p in shared.items()}
        batches: list[TaskBatch] = []
        params: Parameters | None = None
        n_batches = 1 if self.simple_sampling else inner_steps
        for k in range(inner_steps):
            if k < n_batches:
                with self._timer.section("sampling"):
                    rollout = self._sampler.collect(venv, tasks, params, shared, generator, on_step=on_step)
                if rollout is None:
                    return None
                batches.append(self._advantages(rollout))
            with self._timer.section("inner_update"), th.enable_grad():
                current = stack_for_tasks(theta, len(tasks)) if params is None else params
                new_params, _ = self._inner_step(current, shared, batches[min(k, n_batches - 1)], first_order=True)
                params = {name: p.detach().requires_grad_(True) for name, p in new_params.items()}
        assert params is not None
        return batches, {name: p.detach() for name, p in params.items()}, None

    def _adapt_keeping_chain(
        self, venv: Any, tasks: list[Any], generator: th.Generator, on_step: StepHook | None
    ) -> tuple[list[TaskBatch], Parameters, InnerChain | None] | None:
        shared = {name: p.detach() for name, p in self._theta()[1].items()}
        with self._timer.section("sampling"):
            rollout = self._sampler.collect(venv, tasks, None, shared, generator, on_step=on_step)
        if rollout is None:
            return None
        batches = [self._advantages(rollout)]
        with self._timer.section("inner_update"):
            chain = self._inner_chain_at_theta(batches, len(tasks))
        return batches, {name: p.detach() for name, p in chain.params.items()}, chain

    def _collect_meta_batch(
        self,
        venv: Any,
        tasks: list[Any],
        inner_steps: int,
        generator: th.Generator,
        on_step: StepHook | None = None,
        deterministic: bool = False,
        keep_chain: bool = False,
    ) -> MetaBatch | None:
        """Pre- and post-update batches of ``tasks``; ``keep_chain``: keep the inner chain for the meta-objective
        (:meth:`_adapt_on`)."""
        sampled = self._sample_adapted(venv, tasks, inner_steps, generator, on_step, deterministic, keep_chain)
        if sampled is None:
            return None
        pre_batches, post, chain = sampled
        post_batch = self._advantages(post, fit_on=[batch.rollout for batch in pre_batches])
        return MetaBatch(tasks=tasks, pre_update=pre_batches, post_update=post_batch, inner_chain=chain)

    def _sample_adapted(
        self,
        venv: Any,
        tasks: list[Any],
        inner_steps: int,
        generator: th.Generator,
        on_step: StepHook | None = None,
        deterministic: bool = False,
        keep_chain: bool = False,
    ) -> tuple[list[TaskBatch], Rollout, InnerChain | None] | None:
        """:meth:`_collect_meta_batch` without the post-update batch's advantages (the evaluation needs none)."""
        adapted = self._adapt_on(venv, tasks, inner_steps, generator, on_step, keep_chain)
        if adapted is None:
            return None
        pre_batches, params, chain = adapted
        with self._timer.section("sampling"):
            shared = {name: p.detach() for name, p in self._theta()[1].items()}
            post = self._sampler.collect(venv, tasks, params, shared, generator, deterministic, on_step)
        return None if post is None else (pre_batches, post, chain)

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
            self._require_env(), self._sample_training_tasks(), self.inner_steps, self._generator, keep_chain=True
        )
        assert data is not None
        loss, _ = self._meta_objective(data, diagnostics=False)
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
        pre, post, stats, successes = [], [], [], []
        for venv, chunk in self._env_for_tasks(tasks):
            sampled = self._sample_adapted(venv, chunk, 1, self._eval_generator, deterministic=deterministic)
            assert sampled is not None
            pre_batches, adapted, _ = sampled
            pre.append(pre_batches[0].rollout.mean_episode_returns())
            post.append(adapted.mean_episode_returns())
            stats.extend(adapted.episode_stats)
            successes.append(adapted.success_rates())
        n = len(tasks)
        reported = [s for s in successes if s is not None]
        return MetaEvalReport(
            family="maml",
            before_returns=np.concatenate(pre)[:n],
            adapted_returns=np.concatenate(post)[:n],
            heuristics={key: value[:n] for key, value in heuristics_from_episode_stats(stats[:n]).items()},
            success_rates=np.concatenate(reported)[:n] if len(reported) == len(successes) else None,
        )
