"""MAML's per-task pre-update budget in episodes and its learned inner step sizes (scalar, per tensor, Meta-SGD)."""

from __future__ import annotations

from typing import Any

import pytest
import torch as th

from sb3_meta import MAML
from sb3_meta.common.envs.maml_tasks import PointNavigationEnv
from sb3_meta.maml.maml import FirstEpisodeAdvantages
from sb3_meta.maml.objective import AdvantageEstimator
from sb3_meta.maml.sampling import Rollout

TINY: dict[str, Any] = {"n_tasks": 2, "n_steps_per_task": 8, "eval_freq": 0}


def point() -> PointNavigationEnv:
    return PointNavigationEnv(horizon=3)


def test_pre_update_episodes_sets_envs_per_task_and_refuses_contradictions() -> None:
    model = MAML("MlpPolicy", point, pre_update_episodes=4, seed=0, **TINY)
    assert model.envs_per_task == 4 and model.env is not None and model.env.num_envs == 8
    assert MAML("MlpPolicy", point, seed=0, **TINY).envs_per_task == 4  # the old default without it
    with pytest.raises(ValueError, match="envs_per_task=2 contradicts pre_update_episodes=4"):
        MAML("MlpPolicy", point, pre_update_episodes=4, envs_per_task=2, **TINY)
    with pytest.raises(ValueError, match="not a multiple of pre_update_episodes=3"):
        MAML("MlpPolicy", point, pre_update_episodes=3, **TINY)
    bad: Any
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="pre_update_episodes must be a positive integer"):
            MAML("MlpPolicy", point, pre_update_episodes=bad, **TINY)


def _rollout(dones: list[list[bool]], rewards: list[list[float]]) -> Rollout:
    n_envs, steps = len(dones), len(dones[0])
    return Rollout(
        observations=th.zeros(1, n_envs * steps, 1),
        actions=th.zeros(1, n_envs * steps, 1),
        log_probs=th.zeros(1, n_envs * steps),
        rewards=th.tensor(rewards),
        dones=th.tensor(dones),
        time_steps=th.zeros(n_envs, steps),
        values=None,
        last_values=None,
    )


def test_first_episode_advantages_keep_only_each_sub_envs_first_episode() -> None:
    from gymnasium import spaces

    estimator = AdvantageEstimator("none", 1.0, 1.0, False, spaces.Box(-1, 1, (1,)))
    wrapped = FirstEpisodeAdvantages(estimator, normalize=False, envs_per_task=2)
    # sub-env 0: an episode of 2 steps then a second one; sub-env 1: one episode cut by the batch end
    rollout = _rollout([[False, True, False, True], [False, False, False, False]], [[1, 2, 4, 8], [1, 1, 1, 1]])
    batch = wrapped(rollout)
    # reward-to-go of the first episode (3, 2), nothing after its end; the cut episode kept whole
    assert th.equal(batch.advantages, th.tensor([[3.0, 2.0, 0.0, 0.0, 4.0, 3.0, 2.0, 1.0]]))
    post = wrapped(rollout, fit_on=[rollout])  # a post-update batch stays whole
    assert th.equal(post.advantages, th.tensor([[3.0, 2.0, 12.0, 8.0, 4.0, 3.0, 2.0, 1.0]]))
    normalized = FirstEpisodeAdvantages(estimator, normalize=True, envs_per_task=2)(rollout).advantages
    kept = normalized[normalized != 0]
    assert kept.numel() == 6 and abs(kept.mean().item()) < 1e-6 and abs(kept.std().item() - 1) < 1e-5


@pytest.mark.parametrize(("mode", "size"), [("scalar", 1), ("tensor", None), (True, None), ("parameter", -1)])
def test_learned_inner_lr_modes(mode: bool | str, size: int | None) -> None:
    model = MAML("MlpPolicy", point, learn_inner_lr=mode, inner_lr=0.01, seed=0, **TINY)
    named = dict(model.policy.named_parameters())
    n_adapted = sum(named[name].numel() for name in model._adapted_names)
    expected = {1: 1, None: len(model._adapted_names), -1: n_adapted}[size]
    assert model.inner_lr_values is not None and model.inner_lr_values.shape == (expected,)
    assert th.all(model.inner_lr_values == 0.01)  # starts at inner_lr
    before = model.inner_lr_values.detach().clone()
    model.learn(16)
    after = model.inner_lr_values.detach()
    assert not th.equal(before, after)
    if mode == "parameter":  # Meta-SGD: the step sizes of one tensor move apart
        first = model.inner_lrs[0]
        assert first.shape == named[model._adapted_names[0]].shape
        assert first.unique().numel() > 1
    if mode == "scalar":
        assert th.all(model.inner_lrs == after[0])


def test_meta_sgd_step_sizes_apply_elementwise() -> None:
    """One adapted parameter per step size: zeroing the step size of one entry leaves that entry unadapted."""
    model = MAML("MlpPolicy", point, learn_inner_lr="parameter", inner_lr=0.5, seed=0, **TINY)
    with th.no_grad():
        model.inner_lr_values.zero_()  # type: ignore[union-attr]
        model.inner_lr_values[0] = 0.5  # type: ignore[index]
    theta = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    adapted = dict(model.adapt(model.held_out_tasks()[0], seed=0).named_parameters())
    changed = [(name, int((adapted[name] != theta[name]).sum())) for name in model._adapted_names if name in adapted]
    assert changed[0] == (model._adapted_names[0], 1)  # the one entry with a step size moved...
    assert sum(count for _, count in changed) == 1  # ...and nothing else


def test_unknown_inner_lr_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="Unknown learn_inner_lr 'elementwise'"):
        MAML("MlpPolicy", point, learn_inner_lr="elementwise", **TINY)


def test_learned_inner_lr_survives_save_and_load(tmp_path: object) -> None:
    from pathlib import Path

    model = MAML("MlpPolicy", point, learn_inner_lr="parameter", inner_lr=0.01, seed=0, **TINY)
    model.learn(16)
    path = Path(str(tmp_path)) / "m.zip"
    model.save(path)
    loaded = MAML.load(path, env=point)
    assert th.equal(loaded.inner_lr_values, model.inner_lr_values)  # type: ignore[arg-type]
    loaded.learn(16, reset_num_timesteps=False)


@pytest.mark.parametrize("budget", ["small", "full"])
def test_the_experiments_maml_budget_is_eight_pre_update_episodes(budget: str) -> None:
    from sb3_meta.experiments import BUDGETS

    hyperparameters = {**BUDGETS[budget].hyperparameters("maml"), "n_tasks": 2}
    model = MAML("MlpPolicy", "KrazyWorld-v0", seed=0, **hyperparameters)
    assert model.pre_update_episodes == 8 and model.envs_per_task == 8 and model.n_steps_per_task == 128
    assert isinstance(model._advantages, FirstEpisodeAdvantages)
    assert BUDGETS[budget].meta_iteration_steps("maml") == 32 * 128 * 2
    model.learn(1)
    assert model.num_timesteps == 2 * 128 * 2  # one meta-iteration: pre- and post-update batches of 128 steps
