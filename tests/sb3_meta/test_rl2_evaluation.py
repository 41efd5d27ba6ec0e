"""RL²'s evaluation loop: trials run as a queue in the sub-envs, and the policy's fused step, against the
batches of ``venv.num_envs`` trials and ``predict`` that they replace."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_meta import RL2, TrialWrapper
from sb3_meta.common.envs.scripted import ScriptedTaskEnv
from sb3_meta.common.threads import torch_threads
from sb3_meta.common.wrappers.vec_trial import next_task_setter
from sb3_meta.rl2 import evaluation


@pytest.fixture(scope="module")
def model() -> RL2:
    pytest.importorskip("krazy_gym")
    model = RL2("MlpLstmPolicy", "KrazyWorld-v0", n_envs=4, n_steps=8, seed=3, eval_freq=0, verbose=0)
    generator = th.Generator().manual_seed(2)
    with th.no_grad():  # weights large enough that the most likely action changes with the input
        for parameter in model.policy.parameters():
            parameter.copy_(th.randn(parameter.shape, generator=generator))
    return model


def trials(model: RL2, tasks: list[Any], monkeypatch: pytest.MonkeyPatch, queue: bool, fused: bool) -> Any:
    with monkeypatch.context() as patch:
        patch.setattr(model, "_fast_paths", fused)
        with torch_threads(1):
            return evaluation.run_trials(model, model._eval_env(4), tasks, deterministic=True, seed=5, queue=queue)


@pytest.mark.parametrize("fused", [False, True], ids=["predict", "fused step"])
def test_queued_trials_give_each_task_its_own_trial(model: RL2, monkeypatch: pytest.MonkeyPatch, fused: bool) -> None:
    # Krazy World is deterministic given the task, so with the most likely actions a task's trial is the same
    # wherever and whenever it runs: the queue must give every task exactly the returns and statistics that
    # batches of 4 give, whose trials of unequal lengths it interleaves (a task given the wrong sub-env's
    # steps, or a hidden state carried from the previous trial, changes them). The fused step and predict
    # round the LSTM differently in the last bit, which these chaotic random weights amplify over a trial, so
    # each is compared with itself (test_rl2_fast.py compares them step by step).
    tasks = model.held_out_tasks()[:11]
    returns, stats, successes = trials(model, tasks, monkeypatch, queue=False, fused=fused)
    got = trials(model, tasks, monkeypatch, queue=True, fused=fused)
    np.testing.assert_array_equal(got[0], returns)
    assert got[1] == stats
    np.testing.assert_array_equal(got[2], successes)
    assert len({tuple(row) for row in returns}) > 3, "the tasks' trials differ"
    assert len({str(per_task) for per_task in stats}) == len(tasks)


def test_queued_trials_take_fewer_steps(model: RL2, monkeypatch: pytest.MonkeyPatch) -> None:
    venv = model._eval_env(4)
    steps = {"n": 0}
    step = venv.step

    def counted(actions: np.ndarray) -> Any:
        steps["n"] += 1
        return step(actions)

    monkeypatch.setattr(venv, "step", counted)
    tasks = model.held_out_tasks()[:16]
    counts = []
    for queue in (False, True):
        steps["n"] = 0
        trials(model, tasks, monkeypatch, queue=queue, fused=True)
        counts.append(steps["n"])
    assert counts[1] < 0.9 * counts[0]


def test_next_task_setter_finds_the_trial_wrappers() -> None:
    venv = DummyVecEnv([lambda: TrialWrapper(ScriptedTaskEnv(episode_length=1), 2) for _ in range(2)])
    set_next_task = next_task_setter(venv)
    assert set_next_task is not None
    venv.reset()
    set_next_task(1, 77)
    venv.step(np.zeros(2, dtype=int))
    obs, _, dones, _ = venv.step(np.zeros(2, dtype=int))
    assert dones.all() and obs[1][0] == 77 and obs[0][0] != 77
    assert next_task_setter(DummyVecEnv([lambda: ScriptedTaskEnv()])) is None
    with pytest.raises(ValueError, match="at least one task"):
        evaluation.run_trials(None, venv, [])
