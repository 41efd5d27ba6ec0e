"""The meta-training benchmark runs end to end (at a tiny size, so that it cannot rot)."""

from __future__ import annotations

import pytest
import torch as th

from sb3_meta.maml import benchmark


def test_benchmark_runs_at_tiny_size(capsys: pytest.CaptureFixture[str]) -> None:
    threads = th.get_num_threads()
    result = benchmark.run(
        ["--regimes", "ppo", "--n-tasks", "2", "--n-steps-per-task", "8", "--envs-per-task", "2", "--iterations", "2"]
        + ["--ppo-n-steps", "8", "--threads", "2"]
    )
    assert th.get_num_threads() == threads  # --threads holds during the runs only
    assert result["emaml_steps_per_s"] > 0 and result["ppo_steps_per_s"] > 0 and result["cpu_ratio"] > 0
    emaml = result["emaml_runs"][0]
    assert emaml["steps"] == 2 * 2 * 8 * 2  # two timed iterations of pre- and post-update sampling
    assert min(emaml[f"{key}_s"] for key in benchmark.SPLIT) > 0
    assert abs(sum(emaml[f"{key}_s"] for key in (*benchmark.SPLIT, "other")) - emaml["seconds"]) < 1e-6
    assert "ratio" in capsys.readouterr().out


def test_baseline_regime_times_both_fits_and_restores_the_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_meta.common.baselines import LinearFeatureBaseline

    seen: list[bool] = []
    fit = LinearFeatureBaseline.fit

    def recording_fit(self, features, returns):  # type: ignore[no-untyped-def]
        seen.append(self.kernel_form)
        return fit(self, features, returns)

    monkeypatch.setattr(LinearFeatureBaseline, "fit", recording_fit)
    result = benchmark.run(["--regimes", "baseline", "--baseline-envs", "KrazyWorld-v0", "--iterations", "1"])
    rates = result["baseline"]["KrazyWorld-v0"]["rates"]
    assert len(rates["as is"]) == len(rates["normal equations"]) == 1 and min(min(rates.values())) > 0
    assert set(seen) == {True, False}  # each variant's fits ran under its own setting
    assert LinearFeatureBaseline.kernel_form is True


def test_readme_block_runs_in_a_fresh_process_with_and_without_one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    # the real block takes minutes: a stand-in that fails unless the one-thread variant really has one thread
    monkeypatch.setattr(benchmark, "README_BLOCK", "import os\nif torch.get_num_threads() != 1: os._exit(3)\n")
    assert benchmark.time_readme_block(100, one_thread=True) >= 0
    monkeypatch.setattr(benchmark, "README_BLOCK", "assert TIMESTEPS == 640\n")
    result = benchmark.run(["--regimes", "threads", "--readme-timesteps", "640"])["threads"]
    assert len(result["as_written_runs"]) == len(result["one_thread_runs"]) == 1
    assert result["slowdown"] == result["as_written_s"] / result["one_thread_s"]


def test_ppo_batch_size_option_reaches_ppo(monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[dict] = []

    class RecordingPPO(benchmark.PPO):  # type: ignore[misc, name-defined]
        def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
            built.append(kwargs)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(benchmark, "PPO", RecordingPPO)
    benchmark.time_ppo("KrazyWorld-v0", 2, None, 0, n_steps=8, batch_size=4)
    benchmark.time_ppo("KrazyWorld-v0", 2, None, 0, n_steps=8)
    assert [kwargs["batch_size"] for kwargs in built] == [4, 16]  # given, else the whole rollout
    assert built[0]["n_steps"] == 8
