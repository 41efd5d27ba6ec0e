"""The RL2 benchmark module runs end to end at tiny size (its figures come from the full-size run)."""

from __future__ import annotations

import pytest

from sb3_meta.rl2.benchmark import main


def test_benchmark_runs_at_tiny_size(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--env", "sb3_meta.common.envs.bandit:HiddenArmBandit-v0", "--timesteps", "32", "--repeats", "1"]
    argv += ["--episodes-per-trial", "2", "--n-envs", "2", "--n-steps", "16", "--batch-size", "16"]
    # --threads 0 keeps torch's thread count: toggling it in-process can upset other tests (see test_zoo.run).
    result = main([*argv, "--n-epochs", "1", "--lstm-hidden-size", "8", "--threads", "0"])
    assert [len(rates) for rates in result["rates"].values()] == [1, 1]
    assert all(rate > 0 for rates in result["rates"].values() for rate in rates)
    assert result["speedup"] == pytest.approx(result["medians"]["RL2"] / result["medians"]["RecurrentPPO"])
    assert "speedup (ratio of medians)" in capsys.readouterr().out
