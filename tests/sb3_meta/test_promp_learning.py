"""ProMP's learning tests (slow: ``pytest -m slow tests/sb3_meta/test_promp_learning.py``), beside MAML's in
``test_maml_learning.py``: after meta-training, one inner step on held-out tasks must clearly beat the pre-update
policy, and the post-update policy must beat the untrained one after the same inner step."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_meta import ProMP, evaluate_meta_policy
from sb3_meta.common.envs.maml_tasks import PointNavigationEnv, TwoArmedBanditEnv

pytestmark = pytest.mark.slow


def test_bandit_post_update_finds_the_good_arm() -> None:
    # One outer step per meta-batch, as MAML's bandit test, and the means over 3 seeds. ProMP's default 5 PPO
    # steps overfit these 10-step task batches. The pre-update policy then turns deterministic, which no inner
    # step can adapt: post-update 0.916 / 0.562 / 0.973 for seeds 0-2 at 30k steps, all three near 0.56 at 60k.
    # MAML with meta_steps=5 degrades the same way (0.931 / 0.770 / 0.664). With one step: 0.944 / 0.983 / 0.964.
    pre, post, untrained = [], [], []
    for seed in (0, 1, 2):
        model = ProMP(
            "MlpPolicy",
            TwoArmedBanditEnv,
            n_tasks=16,
            n_steps_per_task=10,
            envs_per_task=10,
            inner_lr=0.5,
            meta_steps=1,
            seed=seed,
            eval_freq=0,
        )
        model.learn(30_000)
        report = evaluate_meta_policy(model, model.held_out_tasks(), controls=True)
        pre.append(report.pre_update_returns.mean())  # type: ignore[union-attr]
        post.append(report.post_update_returns.mean())  # type: ignore[union-attr]
        untrained.append(report.untrained.post_update_returns.mean())  # type: ignore[union-attr]
    pre_mean, post_mean, untrained_mean = (np.mean(values) for values in (pre, post, untrained))
    assert post_mean > 0.9 and post_mean - pre_mean > 0.3 and post_mean > untrained_mean + 0.05, (pre, post, untrained)


def test_point_navigation_post_update_gets_closer_to_the_goal() -> None:
    # Box actions: the Gaussian policy's closed-form KL and LVC ratio
    model = ProMP(
        "MlpPolicy",
        PointNavigationEnv,
        n_tasks=20,
        n_steps_per_task=200,
        envs_per_task=10,
        inner_lr=0.3,
        seed=0,
        eval_freq=0,
    )
    before = evaluate_meta_policy(model, model.held_out_tasks())
    model.learn(200_000)
    after = evaluate_meta_policy(model, model.held_out_tasks())
    gap = after.post_update_returns.mean() - after.pre_update_returns.mean()  # type: ignore[union-attr]
    gain = after.post_update_returns.mean() - before.post_update_returns.mean()  # type: ignore[union-attr]
    assert gap > 1.5 and gain > 1.5, (gap, gain)
