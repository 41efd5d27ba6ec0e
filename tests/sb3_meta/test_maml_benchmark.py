"""The meta-training benchmark runs end to end (at a tiny size, so that it cannot rot)."""

from __future__ import annotations

import pytest

from sb3_meta.maml import benchmark


def test_benchmark_runs_at_tiny_size(capsys: pytest.CaptureFixture[str]) -> None:
    result = benchmark.run(
        ["--n-tasks", "2", "--n-steps-per-task", "8", "--envs-per-task", "2", "--iterations", "2", "--ppo-n-steps", "8"]
    )
    assert result["emaml_steps_per_s"] > 0 and result["ppo_steps_per_s"] > 0
    emaml = result["emaml_runs"][0]
    assert emaml["steps"] == 2 * 2 * 8 * 2  # two timed iterations of pre- and post-update sampling
    assert min(emaml[f"{key}_s"] for key in benchmark.SPLIT) > 0
    assert abs(sum(emaml[f"{key}_s"] for key in (*benchmark.SPLIT, "other")) - emaml["seconds"]) < 1e-6
    assert "ratio" in capsys.readouterr().out
