"""MAML / EMAML on Krazy World: the batched env, the heuristics of the test protocol, CnnPolicy on images."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import krazy_gym
from krazy_gym import KrazyTask
from sb3_meta import EMAML, MAML, evaluate_meta_policy

TINY = {"n_tasks": 2, "n_steps_per_task": 24, "envs_per_task": 2, "eval_freq": 0, "meta_steps": 1}


def innermost(venv: object) -> object:
    while hasattr(venv, "venv"):
        venv = venv.venv
    return venv


@pytest.mark.parametrize("algo", [MAML, EMAML])
def test_krazy_world_local_observations(algo: type[MAML], tmp_path: Path) -> None:
    # 100 steps per sub-env, the env's horizon: every task's post-update batch ends an episode (energy tiles can
    # make an episode outlast a shorter batch), so the heuristics below exist whatever tasks the stream draws.
    model = algo("MlpPolicy", "KrazyWorld-v0", seed=0, **{**TINY, "n_steps_per_task": 200})
    assert type(innermost(model.env)).__name__ == "KrazyWorldVecEnv"  # krazy_gym's batched env
    model.learn(800)
    assert model.num_timesteps == 800  # pre- and post-update samples of both tasks
    tasks = model.held_out_tasks()[:3]
    report = evaluate_meta_policy(model, tasks)
    assert report.pre_update_returns is not None and report.pre_update_returns.shape == (3,)
    assert set(report.heuristics) == {"tile_types_visited", "death_tile_deaths", "goals"}
    assert all(values.shape == (3,) for values in report.heuristics.values())
    assert np.allclose(report.heuristics["goals"], report.post_update_returns)  # reward = goals collected
    env = gym.make("KrazyWorld-v0")
    obs, _ = env.reset(seed=0, options={"task": tasks[0]})
    action, _ = model.adapt(tasks[0], seed=0).predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env="KrazyWorld-v0")
    for a, b in zip(
        model.adapt(tasks[1], seed=5).parameters(), loaded.adapt(tasks[1], seed=5).parameters(), strict=True
    ):
        assert th.equal(a, b)


def test_krazy_world_images_with_cnn_policy() -> None:
    cnn = {**TINY, "n_steps_per_task": 64, "envs_per_task": 4}  # enough steps to collect a goal or two
    model = EMAML("CnnPolicy", "krazy_gym:KrazyWorld-Image-v0", seed=0, **cnn)
    assert model.observation_space.shape == (3, 40, 40)  # transposed for SB3's CNN
    model.learn(256)
    task = model.held_out_tasks()[0]
    env = gym.make("KrazyWorld-Image-v0")
    obs, _ = env.reset(seed=0, options={"task": task})
    action, _ = model.adapt(task, seed=0).predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    # A board of goals: every pre-update episode collects some, so the inner step must move the parameters (on a
    # drawn task a short random batch may collect none, and then there is no gradient to follow).
    goals = KrazyTask.from_ascii(["A" + "G" * 9] + ["G" * 10] * 9)
    adapted = model.adapt(goals, seed=0)
    assert any(not th.equal(a, b) for a, b in zip(adapted.parameters(), model.policy.parameters(), strict=True))


def test_krazy_gym_ids_are_recognised() -> None:
    assert "KrazyWorld-v0" in krazy_gym.registered_ids()
