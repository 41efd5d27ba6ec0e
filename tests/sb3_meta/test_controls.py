"""evaluate_meta_policy's controls (untrained policy after the same adaptation, random agent), its trials per
task, and the experiment's RL² configuration (a critic with memory)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from sb3_contrib.common.recurrent.type_aliases import RNNStates

from sb3_meta import MAML, RL2, evaluate_meta_policy
from sb3_meta.common.evaluation import (
    DEFAULT_TRIALS_PER_TASK,
    MetaEvalReport,
    _average_trials,
    heuristics_from_episode_stats,
    untrained_weights,
)
from sb3_meta.experiments import BUDGETS, held_out_tasks

ENV = "KrazyWorld-v0"
MAML_TINY: dict[str, Any] = {
    "n_tasks": 2,
    "n_steps_per_task": 32,
    "envs_per_task": 2,
    "eval_freq": 0,
    "policy_kwargs": {"net_arch": [8]},
}
RL2_TINY: dict[str, Any] = {
    "n_envs": 2,
    "n_steps": 32,
    "batch_size": 32,
    "n_epochs": 1,
    "episodes_per_trial": 2,
    "explore_episodes": 1,
    "eval_freq": 0,
    "policy_kwargs": {"lstm_hidden_size": 8, "net_arch": [8]},
}


@pytest.fixture(scope="module")
def tasks() -> list[Any]:
    return held_out_tasks(ENV, 4)


def flat(model: Any) -> th.Tensor:
    return th.cat([p.detach().reshape(-1) for p in model.policy.parameters()])


def test_maml_untrained_control_does_not_depend_on_training_and_restores_the_model(tasks: list[Any]) -> None:
    trained = MAML("MlpPolicy", ENV, seed=3, learn_inner_lr=True, **MAML_TINY)
    trained.learn(1000)
    fresh = MAML("MlpPolicy", ENV, seed=3, learn_inner_lr=True, **MAML_TINY)
    weights, lrs = flat(trained), trained.inner_lr_values.detach().clone()  # type: ignore[union-attr]
    report = evaluate_meta_policy(trained, tasks, controls=True)
    reference = evaluate_meta_policy(fresh, tasks, controls=True)
    assert report.untrained is not None and reference.untrained is not None
    # the control is the same untrained policy at the starting inner lr, whatever the model learned
    np.testing.assert_array_equal(report.untrained.post_update_returns, reference.untrained.post_update_returns)
    np.testing.assert_array_equal(report.untrained.pre_update_returns, reference.untrained.pre_update_returns)
    assert trained.inner_lr_values is not None
    assert th.equal(flat(trained), weights) and th.equal(trained.inner_lr_values, lrs)  # restored
    np.testing.assert_allclose(report.meta_learning_gain, report.adapted_returns - report.untrained.adapted_returns)
    assert report.post_update_returns is not None
    assert np.array_equal(report.adapted_returns, report.post_update_returns)
    assert report.random_returns is not None and report.random_returns.shape == (len(tasks),)


def test_the_controls_leave_the_models_next_evaluation_unchanged(tasks: list[Any]) -> None:
    second = []
    for controls in (False, True):
        model = MAML("MlpPolicy", ENV, seed=1, **MAML_TINY)
        evaluate_meta_policy(model, tasks, controls=controls)
        second.append(evaluate_meta_policy(model, tasks).post_update_returns)
    np.testing.assert_array_equal(second[0], second[1])


def test_untrained_weights_are_a_fresh_policy_of_the_same_architecture() -> None:
    model = MAML("MlpPolicy", ENV, seed=0, **MAML_TINY)
    model.learn(500)
    th.manual_seed(11)
    expected = model.policy_class(model.observation_space, model.action_space, model.lr_schedule, **model.policy_kwargs)
    with untrained_weights(model, 11):
        assert th.equal(flat(model), th.cat([p.detach().reshape(-1) for p in expected.parameters()]))


def test_rl2_untrained_control_is_the_starting_policy_and_trials_are_averaged(tasks: list[Any]) -> None:
    model = RL2("MlpLstmPolicy", ENV, seed=5, **RL2_TINY)
    start = evaluate_meta_policy(model, tasks, trials_per_task=2)
    model.learn(256)
    report = evaluate_meta_policy(model, tasks, trials_per_task=2, controls=True)
    assert report.untrained is not None and report.episode_returns is not None
    # an untrained recurrent policy (the run's seed) over the same trials: the model's own starting point
    np.testing.assert_array_equal(report.untrained.episode_returns, start.episode_returns)
    th.manual_seed(0)  # the trials sample from torch's global generator
    report = evaluate_meta_policy(model, tasks, trials_per_task=2)
    th.manual_seed(0)
    raw = model._evaluate_meta_policy([task for task in tasks for _ in range(2)])
    assert report.episode_returns is not None and raw.episode_returns is not None
    np.testing.assert_allclose(report.episode_returns, raw.episode_returns.reshape(len(tasks), 2, -1).mean(axis=1))
    np.testing.assert_allclose(report.heuristics["goals"], raw.heuristics["goals"].reshape(len(tasks), 2).mean(1))


def test_rl2_runs_at_least_ten_trials_per_task_by_default(tasks: list[Any], monkeypatch: pytest.MonkeyPatch) -> None:
    model = RL2("MlpLstmPolicy", ENV, seed=0, **RL2_TINY)
    seen: list[int] = []
    original = model._evaluate_meta_policy

    def counting(trial_tasks: list[Any], **kwargs: Any) -> Any:
        seen.append(len(trial_tasks))
        return original(trial_tasks, **kwargs)

    monkeypatch.setattr(model, "_evaluate_meta_policy", counting)
    report = evaluate_meta_policy(model, tasks[:2])
    assert DEFAULT_TRIALS_PER_TASK["rl2"] >= 10 and seen == [2 * DEFAULT_TRIALS_PER_TASK["rl2"]]
    assert report.episode_returns is not None and report.episode_returns.shape == (2, 2)
    with pytest.raises(ValueError, match="trials_per_task must be a positive integer"):
        evaluate_meta_policy(model, tasks, trials_per_task=0)


@pytest.mark.parametrize("budget", ["small", "full"])
def test_the_experiments_rl2_critic_has_memory(budget: str) -> None:
    """The experiment's own RL² configuration: the critic's value of the same observation depends on the trial's
    history (a feed-forward critic of the observation alone would give the same value)."""
    hyperparameters = {**BUDGETS[budget].hyperparameters("rl2"), "n_envs": 2}
    model = RL2("MlpLstmPolicy", ENV, seed=0, **hyperparameters)
    policy: Any = model.policy
    assert policy.shared_lstm or policy.lstm_critic is not None
    obs_dim = model.observation_space.shape[0]  # type: ignore[index]
    rng = np.random.default_rng(0)
    histories = [th.as_tensor(rng.uniform(0, 1, size=(5, obs_dim)), dtype=th.float32) for _ in range(2)]
    last = th.as_tensor(rng.uniform(0, 1, size=(1, obs_dim)), dtype=th.float32)
    values = []
    for history in histories:
        hidden = th.zeros(policy.lstm_actor.num_layers, 1, policy.lstm_actor.hidden_size)
        states = RNNStates((hidden, hidden.clone()), (hidden.clone(), hidden.clone()))
        with th.no_grad():
            for step in th.cat([history, last]):
                _, value, _, states = policy(step[None], states, th.zeros(1))
        values.append(float(value))
    assert values[0] != pytest.approx(values[1], abs=1e-6)


def test_a_task_without_finished_episodes_keeps_the_others_heuristics() -> None:
    # The MAML family's post-update batch can cut every episode of a task (no episode_stats): that task's
    # heuristics are NaN, the others' stay, and the means over tasks and over trials leave the NaN out.
    stats = [[{"goals": 1.0, "death_tile_deaths": 0.0, "tile_types_visited": 0.5}], []]
    heuristics = heuristics_from_episode_stats(stats)
    assert heuristics["goals"][0] == 1.0 and np.isnan(heuristics["goals"][1])
    assert heuristics_from_episode_stats([[], []]) == {}
    report = MetaEvalReport("maml", np.zeros(4), np.ones(4), heuristics={"goals": np.array([1.0, np.nan, 3.0, np.nan])})
    assert report.summary()["goals"] == 2.0
    averaged = _average_trials(report, n_tasks=2, trials=2)  # task-major rows: task 0 = [1, nan], task 1 = [3, nan]
    np.testing.assert_array_equal(averaged.heuristics["goals"], [1.0, 3.0])
    all_cut = MetaEvalReport("maml", np.zeros(1), np.ones(1), heuristics={"goals": np.array([np.nan])})
    assert np.isnan(all_cut.summary()["goals"])
