"""The RL2 benchmark module runs end to end at tiny size (its figures come from the full-size runs)."""

from __future__ import annotations

import pytest

from sb3_meta.rl2.benchmark import LEARNERS, _OldPathRL2, main
from sb3_meta.rl2.buffers import PackedRecurrentRolloutBuffer


def test_benchmark_runs_at_tiny_size(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--env", "sb3_meta.common.envs.bandit:HiddenArmBandit-v0", "--timesteps", "32", "--repeats", "1"]
    argv += ["--episodes-per-trial", "2", "--n-envs", "2", "--n-steps", "16", "--batch-size", "16"]
    # --threads 0 keeps torch's thread count: toggling it in-process can upset other tests (see test_zoo.run).
    result = main([*argv, "--n-epochs", "1", "--lstm-hidden-size", "8", "--threads", "0"])
    assert [len(result["rates"][name]) for name in LEARNERS] == [1, 1, 1]
    assert all(rate > 0 for rates in result["rates"].values() for rate in rates)
    medians = result["medians"]
    assert result["speedup"]["RecurrentPPO"] == pytest.approx(medians["RL2"] / medians["RecurrentPPO"])
    assert result["minutes_per_25M"] == pytest.approx(25e6 / medians["RL2"] / 60)
    # the two parts are CPU time within the timed learn(): positive, and together at most all of it
    for name, parts in result["micros_per_step"].items():
        assert parts["collection"] > 0 and parts["update"] > 0
        assert parts["collection"] + parts["update"] <= 1e6 / medians[name] * 1.001
    out = capsys.readouterr().out
    assert "RL2 / RL2 (old path)" in out and "CPU-minutes" in out and "15x RecurrentPPO" in out


def test_the_old_path_is_sb3_contribs_buffer() -> None:
    from sb3_meta.rl2.benchmark import _trial_vec_env

    venv = _trial_vec_env("sb3_meta.common.envs.bandit:HiddenArmBandit-v0", 2, 2, 0, "dummy")
    old = _OldPathRL2("MlpLstmPolicy", venv, episodes_per_trial=2, explore_episodes=1, n_steps=8, eval_freq=0)
    assert not isinstance(old.rollout_buffer, PackedRecurrentRolloutBuffer)
    assert not old._packed_training()


def test_evaluation_benchmark_runs_at_tiny_size(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--evaluation", "--env", "sb3_meta.common.envs.bandit:HiddenArmBandit-v0", "--trials-per-task", "1"]
    argv += ["--repeats", "1", "--threads", "0"]
    result = main(argv)
    assert result["trials"] == 64 and set(result["seconds"]) == {"previous", "current"}
    assert result["speedup"] == pytest.approx(result["medians"]["previous"] / result["medians"]["current"])
    assert all(steps >= 5 for steps in result["vec_steps"].values())  # 5 episodes a trial, at least one step each
    assert "ratio of medians" in capsys.readouterr().out
