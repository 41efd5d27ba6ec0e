from krazy_gym import benchmark


def test_benchmark_runs_at_tiny_size(capsys):
    medians = benchmark.main(["--steps", "200", "--repeats", "1"])
    names = set(medians)
    for env_id in ("KrazyWorld-v0", "KrazyMaze-v0"):
        for regime in ("fixed task", "new task every reset"):
            wanted = {f"{env_id}, gym.make, {regime}"} | {f"{env_id}, batched x{n}, {regime}" for n in (64, 1024)}
            assert wanted <= names
    assert "FrozenLake-v1 8x8, DummyVecEnv x32" in names
    assert all(value > 0 for value in medians.values())
    assert "vs FrozenLake" in capsys.readouterr().out
