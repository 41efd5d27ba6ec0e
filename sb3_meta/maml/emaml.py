"""E-MAML (Stadie, Yang et al. 2018): MAML plus the exploration term of the paper's Eq. 4."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import Schedule

from sb3_meta.common.held_out import HELD_OUT_TASK_SEED
from sb3_meta.common.validation import Check, check_choice, check_finite, check_integer
from sb3_meta.maml.exploration import (
    dice_exploration_surrogates,
    leave_one_out_mean,
    lvc_correction,
    pre_update_trajectories,
    signal_to_noise,
    task_exploration_surrogates,
    twin_values,
)
from sb3_meta.maml.hyperparameters import MAML_RULES
from sb3_meta.maml.maml import MAML
from sb3_meta.maml.meta_gradient import MetaTerms
from sb3_meta.maml.objective import TaskBatch

EXPLORATION_ESTIMATORS = ("score", "lvc", "dice")
EXPLORATION_BASELINES = ("other_tasks", "same_task")
#: the named exploration weights
PAPER_WEIGHT = "paper"


def _check_exploration_weight(name: str, weight: Any) -> None:
    if isinstance(weight, str):
        if weight != PAPER_WEIGHT:
            raise ValueError(
                f"Unknown {name} {weight!r}: give a number or {PAPER_WEIGHT!r} (λ = 1/T, the paper's Eq. 4 weighting)"
            )
        return
    check_finite(name, weight, hint=f" (or {PAPER_WEIGHT!r}: λ = 1/T)")


#: MAML's checks plus E-MAML's own arguments
EMAML_RULES: dict[str, Check] = {
    **MAML_RULES,
    "exploration_weight": _check_exploration_weight,
    "exploration_estimator": partial(check_choice, choices=EXPLORATION_ESTIMATORS),
    "exploration_baseline": partial(check_choice, choices=EXPLORATION_BASELINES),
    "term_statistics_freq": partial(check_integer, minimum=0, hint=" (0 turns the statistics off)"),
}


class EMAML(MAML):
    """E-MAML, Section 3 of Stadie, Yang et al., "Some Considerations on Learning to Explore via
    Meta-Reinforcement Learning" (2018). It differentiates the post-update objective J(θ) through the sampling
    distribution of the pre-update batches as well, adding the right term of Eq. 4 to MAML's left one:

        ∇J ≈ [MAML term] + λ · (R̂_post − b) · Σ_{τ̄ ∈ D_pre} Σ_t ∇θ log π_θ(ā_t | s̄_t)

    R̂_post is the task's post-update reward per step (detached; the outer surrogate is a mean over steps, so
    this keeps the two terms in their relative weight), b a baseline independent of this task's pre-update
    samples, and the sum runs over the *whole* pre-update batch of every inner step, its log-probabilities
    taken under the θ_k(θ) that sampled it. With λ = 1, the ``"score"`` or ``"dice"`` estimator and VPG inner
    and outer losses the estimate is unbiased for ∇J (checked against the exact gradient by enumeration in
    ``tests/sb3_meta/test_exact_gradient.py``).

    λ's scale. λ = 1 multiplies the sum of log-probabilities over the T pre-update trajectories of a task; the
    paper's Eq. 4 pairs each pre-update trajectory with a post-update return and *averages* over them, which is
    λ = 1/T here (``exploration_weight="paper"``; T ≈ 66 on KrazyWorld-v0 with 500 steps a task).

    Default λ = ``"paper"``, chosen by the sweep ``python -m sb3_meta.maml.lambda_sweep --timesteps 512000
    --seeds 0 1 2`` (KrazyWorld-v0, defaults otherwise, 64 held-out tasks per seed; table and the other options
    in ``sb3_meta/maml/README.md``). At 512k steps the held-out post-update return did not separate the
    values: 0.161 ± 0.007 (λ = 1), 0.162 ± 0.015 (1/T), 0.160 ± 0.013 (0.03), 0.164 ± 0.013 (0, MAML's
    estimator), the untrained control 0.139 ± 0.014 (mean ± s.e. over 3 seeds, goals per episode). What did
    separate them is the term's size: at λ = 1 its gradient is 4.7× the MAML term's (0.078× at 1/T, 0.15× at
    0.03) while its signal-to-noise ratio over the meta-batch is 0.14 (the MAML term's 0.24-0.30), so at λ = 1
    the direction of the meta-update is mostly the term's noise, and on Krazy Maze λ = 1 was measured worse
    than MAML (issue 8). At 1/T the term is a small correction at the paper's own weighting (the estimate is
    then unbiased for MAML's gradient plus 1/T of the exploration part of ∇J); λ = 1 remains the exact ∇J.

    Every parameter not listed here is MAML's (:class:`~sb3_meta.MAML`, same defaults).

    :param exploration_weight: λ, a number (1: the unbiased E-MAML gradient; 0: MAML's estimator) or
        ``"paper"``: λ = 1/T, T the mean number of pre-update trajectories per task in the meta-batch (an
        episode cut by the batch's end counts as one), re-computed every meta-iteration and logged as
        ``train/exploration_weight``
    :param exploration_estimator: how the term is estimated.

        - ``"score"``: the score-function term above.
        - ``"dice"``: the meta-objective written as DiCE (Foerster et al. 2018) with Mao et al.'s (2019)
          baseline, 𝕄(λ log P_θ(D)) (R̂_post + S − ⊥S) + (1 − 𝕄(λ log P_θ(D))) b, S the MAML surrogate. Its
          gradient equals ``"score"``'s on the same samples (same target: ∇J at λ = 1); it differs in the
          derivatives of higher order, which the meta-update does not use.
        - ``"lvc"``: ProMP's low-variance curvature estimator (Rothfuss et al. 2019): the inner VPG surrogate
          mean log π · Â becomes mean r · Â, r = π_θ / ⊥π_θ (λ scales the added curvature). The inner step is
          unchanged; its Jacobian gains α λ mean ∇log π ∇log π^T Â. Its estimate is unbiased for
          G_LVC = E_D[(∂U_LVC/∂θ)^T ∇J_post(U(θ, D))], not for ∇J: it keeps the within-step products of the
          score term and drops those across steps. When the pre-update samples are independent steps
          (horizon 1) and the advantages do not depend on the batch (no normalisation or fitted baseline),
          λ = 1 gives ∇J − G_LVC = O(α²) where MAML's ∇J − G_MAML = O(α) (both tested by enumeration); in
          an MDP the dropped cross-step terms bias it at first order. The R̂_post baseline is unused. Needs
          ``inner_algo="vpg"`` (PPO's inner ratio already has this curvature) and second order.
    :param exploration_baseline: b, both independent of the task's own pre-update batch, so unbiased.

        - ``"other_tasks"``: the leave-one-out mean of the other tasks' R̂_post in the meta-batch (other
          tasks' samples are independent of this one's).
        - ``"same_task"``: an independent pre-/post-update pair on the *same* task: the meta-batch holds
          ``n_tasks / 2`` tasks twice each (independent samples, same θ), and b is the twin's R̂_post. Given
          the task, the twin's samples are independent of this batch, so E[b ∇log P_θ(D) | task] = 0; b
          removes the spread of R̂_post between tasks (how hard a board is) from the term's weight. Needs an
          even ``n_tasks``; the MAML term then sees ``n_tasks / 2`` distinct tasks.
    :param term_statistics_freq: log the term's gradient statistics (``train/exploration_grad_ratio``,
        ``train/exploration_snr``, ``train/maml_term_snr``) every this many meta-iterations; 0: never. They
        need per-task gradients of both terms. The MAML term's are read from the meta loss's own backward pass
        (the MAML term is the rest of the meta loss: the post-update surrogate with the entropy bonus and the
        critic's loss), the E-term's take one shallow backward through the pre-update log-probabilities:
        EMAML on KrazyWorld-v0 at 32 tasks × 500 steps ran 4% slower with them than without (93,387 against
        97,733 env steps per CPU-second, medians of 3), where a separate pass for the MAML term cost 13%.
        ``"lvc"`` also takes a second inner update and two backward passes through it (measured before:
        objective and backward 2.9× as long)
    """

    _allows_exploration: ClassVar[bool] = True
    _rules: ClassVar[dict[str, Check]] = EMAML_RULES

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: Any,
        n_tasks: int = 32,
        n_steps_per_task: int = 500,
        envs_per_task: int | None = None,
        pre_update_episodes: int | None = None,
        inner_algo: str = "vpg",
        inner_lr: float = 0.5,
        inner_steps: int = 1,
        learn_inner_lr: bool | str = False,
        first_order: bool = False,
        simple_sampling: bool = False,
        meta_algo: str = "ppo",
        learning_rate: float | Schedule = 1e-3,
        meta_steps: int = 1,
        clip_range: float = 0.2,
        ent_coef: float = 1e-3,
        vf_coef: float = 0.5,
        gamma: float = 0.99,
        gae_lambda: float = 0.997,
        baseline: str = "linear",
        normalize_advantage: bool = True,
        max_grad_norm: float | None = 1.0,
        inner_max_grad_norm: float | None = None,
        exploration_weight: float | str = PAPER_WEIGHT,
        exploration_estimator: str = "score",
        exploration_baseline: str = "other_tasks",
        term_statistics_freq: int = 1,
        eval_freq: int = 100_000,
        n_eval_tasks: int = 64,
        eval_task_seed: int = HELD_OUT_TASK_SEED,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        n_threads: int | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        self.exploration_estimator = exploration_estimator
        self.exploration_baseline = exploration_baseline
        self.term_statistics_freq = term_statistics_freq
        super().__init__(
            policy,
            env,
            n_tasks=n_tasks,
            n_steps_per_task=n_steps_per_task,
            envs_per_task=envs_per_task,
            pre_update_episodes=pre_update_episodes,
            inner_algo=inner_algo,
            inner_lr=inner_lr,
            inner_steps=inner_steps,
            learn_inner_lr=learn_inner_lr,
            first_order=first_order,
            simple_sampling=simple_sampling,
            meta_algo=meta_algo,
            learning_rate=learning_rate,
            meta_steps=meta_steps,
            clip_range=clip_range,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            gamma=gamma,
            gae_lambda=gae_lambda,
            baseline=baseline,
            normalize_advantage=normalize_advantage,
            max_grad_norm=max_grad_norm,
            inner_max_grad_norm=inner_max_grad_norm,
            exploration_weight=exploration_weight,  # type: ignore[arg-type]
            eval_freq=eval_freq,
            n_eval_tasks=n_eval_tasks,
            eval_task_seed=eval_task_seed,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            n_threads=n_threads,
            _init_setup_model=_init_setup_model,
        )

    def _check_hyperparameters(self, arguments: dict[str, Any]) -> None:
        super()._check_hyperparameters(arguments)
        weight = self.exploration_weight
        if weight != 0 and self.meta_steps > 1:
            raise ValueError(
                f"meta_steps={self.meta_steps} with exploration_weight={weight!r}: the exploration term is not "
                "importance-weighted, so it is only valid at the θ that sampled the pre-update batches (the first "
                "meta epoch); set meta_steps=1 (the paper's experiments) or exploration_weight=0"
            )
        if self.exploration_estimator == "lvc":
            if self.inner_algo != "vpg":
                raise ValueError(
                    "exploration_estimator='lvc' replaces the inner VPG surrogate; inner_algo='ppo' already "
                    "differentiates the ratio π/π_old (LVC's curvature): set inner_algo='vpg' or use 'score'/'dice'"
                )
            if self.first_order:
                raise ValueError(
                    "exploration_estimator='lvc' acts through the Jacobian of the inner step, which first_order=True "
                    "drops: set first_order=False or use exploration_estimator='score'"
                )
        if self.exploration_baseline == "same_task" and self.n_tasks % 2:
            raise ValueError(
                f"exploration_baseline='same_task' runs every task twice: n_tasks must be even, got {self.n_tasks}"
            )

    # ------------------------------------------------------------------------------- the hooks of MAML

    def _sample_training_tasks(self) -> list[Any]:
        tasks = super()._sample_training_tasks()
        if self.exploration_baseline != "same_task":
            return tasks
        return [task for task in tasks[: self.n_tasks // 2] for _ in range(2)]  # twins: [a, a, b, b, ...]

    def _exploration_weight_of(self, pre_update: list[TaskBatch]) -> float:
        if self.exploration_weight == PAPER_WEIGHT:
            rollout = pre_update[0].rollout
            return 1.0 / pre_update_trajectories(rollout.dones, rollout.n_tasks).mean().item()
        return float(self.exploration_weight)

    def _inner_surrogate(self, log_probs: th.Tensor, batch: TaskBatch, exploration_weight: float) -> th.Tensor:
        surrogate = super()._inner_surrogate(log_probs, batch, exploration_weight)
        if self.exploration_estimator == "lvc" and exploration_weight != 0:
            surrogate = surrogate + exploration_weight * lvc_correction(log_probs, batch.advantages)
        return surrogate

    def _exploration_term(self, terms: MetaTerms, diagnostics: bool, logs: dict[str, float]) -> th.Tensor:
        weight = terms.exploration_weight
        logs["exploration_weight"] = weight
        rollout = terms.data.pre_update[0].rollout
        logs["pre_update_trajectories"] = pre_update_trajectories(rollout.dones, rollout.n_tasks).mean().item()
        if weight == 0:
            return th.zeros_like(terms.maml_surrogates)
        returns = terms.data.post_update.rollout.reward_per_step()
        same_task = self.exploration_baseline == "same_task"
        baselines = twin_values(returns) if same_task else leave_one_out_mean(returns)
        # the size of the term's per-task weight |R̂_post − b| (the term's value averages out across tasks)
        logs["exploration_weight_abs"] = (returns - baselines).abs().mean().item()
        weighted_score = weight * task_exploration_surrogates(terms.pre_update_log_probs, returns, baselines)
        if self.exploration_estimator == "score":
            term = weighted_score
        elif self.exploration_estimator == "dice":
            term = dice_exploration_surrogates(
                terms.pre_update_log_probs, returns, baselines, terms.maml_surrogates, weight
            )
        else:  # "lvc": the term is in the inner step's curvature, nothing to add here
            term = th.zeros_like(terms.maml_surrogates)
        if self.exploration_estimator != "lvc":
            logs["exploration_term"] = weighted_score.mean().item()
        iteration = self._n_updates // self.meta_steps
        if diagnostics and self.term_statistics_freq and iteration % self.term_statistics_freq == 0:
            self._term_statistics(terms, weighted_score, logs)
        return term

    def _term_statistics(self, terms: MetaTerms, weighted_score: th.Tensor, logs: dict[str, float]) -> None:
        """Per-task gradient contributions of the two terms (the gradient in task i's copy of θ; with twin tasks,
        per pair), their norm ratio and signal-to-noise ratios over the meta-batch, into ``logs``.

        The MAML term's contributions are those of the rest of the meta loss (the post-update surrogate, the
        entropy bonus and the critic's loss), read from the backward pass of the loss itself: the statistics
        enter ``logs`` when the returned loss is backpropagated, and cost only the E-term's own (shallow)
        backward. LVC's term lives in the inner step's curvature: it takes a second inner update and two
        backward passes through it.
        """
        start = list(terms.start.values())

        def flat(grads: Sequence[th.Tensor | None]) -> th.Tensor:
            tensors = [th.zeros_like(s) if g is None else g for g, s in zip(grads, start, strict=True)]
            return th.cat([g.reshape(g.shape[0], -1) for g in tensors], dim=1).detach()

        def per_task(objective: th.Tensor) -> th.Tensor:
            return flat(th.autograd.grad(objective, start, retain_graph=True, allow_unused=True))

        if self.exploration_estimator == "lvc":  # the term is the difference the added curvature makes
            params, *_ = self._adapted_chain(terms.start, terms.shared, terms.data.pre_update, 0.0)
            plain, _, _ = self._post_update_surrogate(params, terms.shared, terms.data.post_update)
            exploration = per_task(terms.maml_surrogates.sum()) - per_task(plain.sum())
        else:  # "dice" has the same gradient as "score"
            exploration = per_task(weighted_score.sum())
        n_tasks = terms.maml_surrogates.numel()

        def from_loss(loss_grads: Sequence[th.Tensor | None]) -> None:
            # the loss is −mean over tasks of (MAML surrogate + E-term) plus task-averaged bonus and critic terms
            logs.update(self._statistics_of(-n_tasks * flat(loss_grads) - exploration, exploration))

        th.autograd.graph.register_multi_grad_hook(start, from_loss)

    def _statistics_of(self, maml: th.Tensor, exploration: th.Tensor) -> dict[str, float]:
        if self.exploration_baseline == "same_task":  # twins are not independent: a pair is one contribution
            maml, exploration = (g.reshape(-1, 2, g.shape[1]).mean(1) for g in (maml, exploration))
        maml_norm = maml.mean(0).norm().item()
        return {
            "exploration_grad_ratio": exploration.mean(0).norm().item() / max(maml_norm, 1e-12),
            "exploration_snr": signal_to_noise(exploration),
            "maml_term_snr": signal_to_noise(maml),
        }
