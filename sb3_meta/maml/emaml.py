"""E-MAML (Stadie, Yang et al. 2018): MAML plus the exploration term of the paper's Eq. 4."""

from __future__ import annotations

from typing import Any, ClassVar

from sb3_meta.maml.maml import MAML


class EMAML(MAML):
    """E-MAML, Section 3 of Stadie, Yang et al., "Some Considerations on Learning to Explore via
    Meta-Reinforcement Learning" (2018). It differentiates the post-update objective through the sampling
    distribution of the pre-update batches as well, adding the right term of Eq. 4 to MAML's left one:

        ∇J ≈ [MAML term] + λ · (R̂_post − b) · Σ_{τ̄ ∈ D_pre} Σ_t ∇θ log π_θ(ā_t | s̄_t)

    R̂_post is the task's post-update return (detached; per step, matching the per-step mean of the outer
    loss), b the mean of the *other* tasks' R̂_post (independent of this task's pre-update samples, so the
    estimator stays unbiased), and the sum runs over the whole pre-update batch of every inner step, its
    log-probabilities taken under the θ_k(θ) that sampled it. With λ = 1 and VPG inner and outer losses the
    estimate is unbiased for ∇J (checked against the exact gradient in the test suite).

    Every parameter is MAML's (see :class:`~sb3_meta.MAML`) except:

    :param exploration_weight: λ, the weight of the exploration term (1: the unbiased E-MAML gradient; 0: MAML)
    """

    _allows_exploration: ClassVar[bool] = True

    def __init__(self, *args: Any, exploration_weight: float = 1.0, **kwargs: Any) -> None:
        kwargs["exploration_weight"] = exploration_weight
        super().__init__(*args, **kwargs)
