"""EMAML's options around the exploration term: λ by name, baselines, refusals, the logged gradient statistics.

The estimators' targets are checked against exact gradients in ``test_exact_gradient.py``.
"""

from __future__ import annotations

import csv
import inspect
from pathlib import Path
from typing import Any

import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_meta import EMAML, MAML
from sb3_meta.common.envs.maml_tasks import PointNavigationEnv, TwoArmedBanditVecEnv
from sb3_meta.maml import meta_gradient
from sb3_meta.maml.exploration import pre_update_trajectories, signal_to_noise, twin_values
from sb3_meta.maml.lambda_sweep import summarize

TINY = {"n_tasks": 4, "n_steps_per_task": 8, "envs_per_task": 2, "eval_freq": 0}
EXACT = {"meta_algo": "vpg", "baseline": "none", "normalize_advantage": False, "max_grad_norm": None, "ent_coef": 0.0}


def bandit_vec(n_tasks: int = 4) -> TwoArmedBanditVecEnv:
    n_envs = n_tasks * TINY["envs_per_task"]
    return TwoArmedBanditVecEnv(n_envs, tasks=((1.0, 0.25), (0.0, 0.75)), task_probs=(0.4, 0.6))


def navigation() -> PointNavigationEnv:
    return PointNavigationEnv(horizon=3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"meta_steps": 2}, "set meta_steps=1 (the paper's experiments) or exploration_weight=0"),
        ({"exploration_weight": "Paper"}, "give a number or 'paper'"),
        ({"exploration_weight": float("nan")}, "exploration_weight must be a finite number"),
        ({"exploration_estimator": "reinforce"}, "choose one of 'score', 'lvc', 'dice'"),
        ({"exploration_baseline": "mean"}, "choose one of 'other_tasks', 'same_task'"),
        ({"exploration_estimator": "lvc", "inner_algo": "ppo"}, "set inner_algo='vpg'"),
        ({"exploration_estimator": "lvc", "first_order": True}, "set first_order=False"),
        ({"exploration_baseline": "same_task", "n_tasks": 3}, "n_tasks must be even, got 3"),
        ({"term_statistics_freq": -1}, "term_statistics_freq must be an integer >= 0"),
    ],
)
def test_bad_exploration_options(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        EMAML("MlpPolicy", navigation, **{**TINY, **kwargs})


def test_meta_steps_stay_available_without_the_term() -> None:
    assert EMAML("MlpPolicy", navigation, meta_steps=3, exploration_weight=0.0, **TINY).meta_steps == 3
    assert MAML("MlpPolicy", navigation, meta_steps=3, **TINY).meta_steps == 3


def test_the_signature_lists_every_hyperparameter() -> None:
    maml = set(inspect.signature(MAML.__init__).parameters)
    emaml = inspect.signature(EMAML.__init__).parameters
    assert maml <= set(emaml)
    for name in maml - {"self", "exploration_weight"}:
        assert emaml[name].default == inspect.signature(MAML.__init__).parameters[name].default, name
    for name in ("exploration_weight", "exploration_estimator", "exploration_baseline"):
        assert f":param {name}:" in (EMAML.__doc__ or "")


def test_trajectory_count_and_twins() -> None:
    # two tasks, two sub-envs each, 4 steps per sub-env: a done in the last step does not open a trajectory
    dones = th.tensor([[0, 1, 0, 1], [0, 0, 0, 0], [1, 1, 1, 1], [0, 0, 1, 0]])
    assert pre_update_trajectories(dones, 2).tolist() == [3.0, 6.0]
    assert twin_values(th.tensor([1.0, 2.0, 3.0, 4.0])).tolist() == [2.0, 1.0, 4.0, 3.0]


def test_paper_weight_is_one_over_the_trajectories_per_task() -> None:
    model = EMAML("MlpPolicy", navigation, exploration_weight="paper", seed=0, **{**TINY, "n_steps_per_task": 12})
    data = model._collect_meta_batch(model._require_env(), model._sample_training_tasks(), 1, model._generator)
    assert data is not None
    _, logs = model._meta_objective(data)
    # horizon 3, 6 steps per sub-env, 2 sub-envs: 2 episodes each, 4 trajectories a task
    assert logs["pre_update_trajectories"] == 4.0 and logs["exploration_weight"] == pytest.approx(0.25)


def test_same_task_runs_every_task_twice() -> None:
    model = EMAML("MlpPolicy", bandit_vec(6), exploration_baseline="same_task", seed=0, **{**TINY, "n_tasks": 6})
    tasks = model._sample_training_tasks()
    assert len(tasks) == 6 and tasks[0] is tasks[1] and tasks[2] is tasks[3] and tasks[4] is tasks[5]


def test_signal_to_noise() -> None:
    generator = th.Generator().manual_seed(0)
    assert signal_to_noise(th.randn(400, 2000, generator=generator)) < 0.4  # no signal, many parameters
    noise = th.randn(400, 10, generator=generator)
    # mean 0.5 in each of 10 dimensions, unit noise, 400 draws: ‖μ‖ / √(10 / 400) = √2.5 / 0.158 = 10
    assert signal_to_noise(noise + 0.5) == pytest.approx(10.0, rel=0.15)
    assert th.isnan(th.tensor(signal_to_noise(noise[:1])))


def test_signal_to_noise_equals_its_formula_with_the_column_variances() -> None:
    contributions = th.randn(32, 5000, generator=th.Generator().manual_seed(1)) * 0.3 + 0.01
    n = contributions.shape[0]
    noise = contributions.var(dim=0, unbiased=True).sum() / n
    signal = th.clamp(contributions.mean(dim=0).pow(2).sum() - noise, min=0.0)
    expected = float(th.sqrt(signal / noise))
    assert expected > 0.1
    assert signal_to_noise(contributions) == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("estimator", ["score", "dice", "lvc"])
def test_logged_ratio_is_the_norm_of_the_term_over_the_maml_term(estimator: str) -> None:
    model = EMAML(
        "MlpPolicy", bandit_vec(), exploration_weight=1.0, exploration_estimator=estimator, seed=1, **TINY, **EXACT
    )
    data = model._collect_meta_batch(model._require_env(), model._sample_training_tasks(), 1, model._generator)
    assert data is not None
    params = list(model.policy.parameters())

    def gradient() -> th.Tensor:
        loss, logs = model._meta_objective(data)
        grads = th.autograd.grad(loss, params, allow_unused=True, materialize_grads=True)
        return -th.cat([g.reshape(-1) for g in grads]), logs

    with_term, logs = gradient()
    model.exploration_weight = 0.0
    maml, _ = gradient()
    ratio = (with_term - maml).norm() / maml.norm()
    assert ratio > 0.01
    assert logs["exploration_grad_ratio"] == pytest.approx(ratio.item(), rel=1e-4)
    assert {"exploration_snr", "maml_term_snr"} <= set(logs)


@pytest.mark.parametrize(
    "options",
    [
        {"exploration_estimator": "score"},
        {"exploration_estimator": "dice", "baseline": "critic", "vf_coef": 0.5},
        {"exploration_estimator": "score", "exploration_baseline": "same_task", "baseline": "critic", "vf_coef": 0.5},
    ],
)
def test_term_statistics_are_those_of_the_per_task_gradients_of_the_meta_loss(
    monkeypatch: pytest.MonkeyPatch, options: dict[str, Any]
) -> None:
    """The MAML term's contributions are the rest of the meta loss (here with a large entropy bonus and, where
    set, the critic's loss), the E-term's the difference λ makes: both per task, in task i's copy of θ."""
    starts: list[dict[str, th.Tensor]] = []
    stack = meta_gradient.stack_for_tasks

    def recording_stack(params: dict[str, th.Tensor], n_tasks: int) -> dict[str, th.Tensor]:
        starts.append(stack(params, n_tasks))
        return starts[-1]

    monkeypatch.setattr(meta_gradient, "stack_for_tasks", recording_stack)
    model = EMAML(
        "MlpPolicy", "KrazyWorld-v0", n_tasks=4, n_steps_per_task=200, ent_coef=0.1, eval_freq=0, seed=3, **options
    )
    data = model._collect_meta_batch(model._require_env(), model._sample_training_tasks(), 1, model._generator)
    assert data is not None

    def per_task_loss_gradient() -> tuple[th.Tensor, dict[str, float]]:
        loss, logs = model._meta_objective(data)
        start = list(starts[-1].values())
        grads = th.autograd.grad(loss, start, allow_unused=True, materialize_grads=True)
        return th.cat([g.reshape(g.shape[0], -1) for g in grads], dim=1), logs

    model.exploration_weight = 1.0
    with_term, logs = per_task_loss_gradient()
    model.exploration_weight = 0.0
    without, _ = per_task_loss_gradient()
    n_tasks = model.n_tasks  # the loss is a mean over tasks: per-task contributions are n_tasks times its gradient
    maml, exploration = -n_tasks * without, -n_tasks * (with_term - without)
    if options.get("exploration_baseline") == "same_task":
        maml, exploration = (g.reshape(n_tasks // 2, 2, -1).mean(1) for g in (maml, exploration))
    assert exploration.abs().sum() > 0
    # SNRs are in standard errors of the mean, √max(0, ·) of a difference: 1e-3 is float32 rounding near 0
    assert logs["exploration_grad_ratio"] == pytest.approx(
        (exploration.mean(0).norm() / maml.mean(0).norm()).item(), rel=1e-4
    )
    assert logs["exploration_snr"] == pytest.approx(signal_to_noise(exploration), rel=1e-4, abs=1e-3)
    assert logs["maml_term_snr"] == pytest.approx(signal_to_noise(maml), rel=1e-4, abs=1e-3)


def test_term_statistics_arrive_with_the_backward_pass() -> None:
    model = EMAML("MlpPolicy", bandit_vec(), exploration_weight=1.0, seed=1, **TINY)
    data = model._collect_meta_batch(model._require_env(), model._sample_training_tasks(), 1, model._generator)
    assert data is not None
    loss, logs = model._meta_objective(data)
    assert "exploration_snr" not in logs
    loss.backward()
    assert {"exploration_grad_ratio", "exploration_snr", "maml_term_snr"} <= logs.keys()


def test_learn_logs_the_term_statistics(tmp_path: Path) -> None:
    model = EMAML("MlpPolicy", navigation, seed=0, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(2 * 4 * 8)
    with open(tmp_path / "progress.csv") as file:
        (row,) = list(csv.DictReader(file))
    keys = ("exploration_weight", "pre_update_trajectories", "exploration_grad_ratio", "exploration_snr")
    for key in (*keys, "maml_term_snr", "exploration_term", "exploration_weight_abs"):
        assert row[f"train/{key}"] != "", key
    assert float(row["train/exploration_grad_ratio"]) > 0
    quiet = EMAML("MlpPolicy", navigation, seed=0, term_statistics_freq=0, **TINY)
    quiet.set_logger(configure(str(tmp_path / "quiet"), ["csv"]))
    quiet.learn(2 * 4 * 8)
    with open(tmp_path / "quiet" / "progress.csv") as file:
        assert "train/exploration_snr" not in next(csv.DictReader(file))


def test_sweep_summary_measures_gains_against_each_seeds_control() -> None:
    results = [
        {"config": "control", "seed": 0, "post_update_return": 0.1},
        {"config": "control", "seed": 1, "post_update_return": 0.3},
        {"config": "paper", "seed": 0, "post_update_return": 0.2, "exploration_grad_ratio": 0.1},
        {"config": "paper", "seed": 1, "post_update_return": 0.5, "exploration_grad_ratio": 0.3},
    ]
    (row,) = [line for line in summarize(results).splitlines() if line.startswith("| paper |")]
    # gains 0.1 and 0.2: mean 0.15, standard error 0.05; post-update 0.35 ± 0.15
    assert "| 0.350 ± 0.150 | 0.150 ± 0.050 | 0.200 ± 0.100 |" in row


def test_emaml_signature_carries_every_maml_argument() -> None:
    """EMAML spells out its signature (for help() and IDEs): it must not drop or re-default MAML's arguments."""
    maml = inspect.signature(MAML.__init__).parameters
    emaml = inspect.signature(EMAML.__init__).parameters
    assert set(maml) <= set(emaml), sorted(set(maml) - set(emaml))
    changed = {name for name in maml if maml[name].default != emaml[name].default}
    assert changed == {"exploration_weight"}
