from krazy_gym import benchmark


def test_benchmark_runs_at_tiny_size(capsys):
    medians = benchmark.main(["--steps", "200", "--repeats", "1"])
    names = set(medians)
    for env_id in ("KrazyWorld-v0", "KrazyMaze-v0"):
        assert {f"{env_id}, batched x64", f"{env_id}, batched x1024", f"{env_id}, gym.make, fixed task"} <= names
    assert "FrozenLake-v1 8x8, DummyVecEnv x32" in names
    assert all(value > 0 for value in medians.values())
    assert "vs FrozenLake" in capsys.readouterr().out
