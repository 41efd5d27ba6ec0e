"""Env-stepping speed of krazy_gym against gymnasium references, measured in one run.

    python -m krazy_gym.benchmark [--steps 20000] [--repeats 5]

For KrazyWorld-v0 and KrazyMaze-v0, in both task regimes (one task fixed per env, the meta-RL regime; a new
task drawn at every reset, as registered, the regime of plain multi-task RL): one env through ``gym.make``,
and the batched vector env at 64 and 1024 sub-envs. As references, ``FrozenLake-v1`` (8x8) in SB3's
``DummyVecEnv`` with 32 envs (for the batched envs) and one ``FrozenLake-v1`` env (for the single ones), and
one ``MiniGrid-DoorKey-8x8-v0`` env if minigrid is installed. Actions are uniform random; every figure is the
median over ``--repeats`` interleaved rounds of env steps per second, and every ratio is to FrozenLake
measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import krazy_gym

Measure = Callable[[int], float]


def single_env(env_id: str, fixed_task: bool = False) -> Measure:
    env = gym.make(env_id)
    env.reset(seed=0)
    if fixed_task:
        env.unwrapped.set_task(env.unwrapped.get_task())  # type: ignore[attr-defined]
    actions = np.random.default_rng(0).integers(0, env.action_space.n, 1_000_000).tolist()  # type: ignore[attr-defined]

    def run(steps: int) -> float:
        start = time.perf_counter()
        for action in actions[:steps]:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - start)

    return run


def vec_env(venv: VecEnv) -> Measure:
    venv.reset()
    rng = np.random.default_rng(0)
    n_actions = int(venv.action_space.n)  # type: ignore[attr-defined]

    def run(steps: int) -> float:
        # At least 100 batched steps per round, so that a round of a wide env is not a handful of calls.
        batches = rng.integers(0, n_actions, (max(100, steps // venv.num_envs), venv.num_envs))
        start = time.perf_counter()
        for actions in batches:
            venv.step(actions)
        return batches.size / (time.perf_counter() - start)

    return run


def krazy_vec_env(env_id: str, n_envs: int, fixed_tasks: bool = True) -> VecEnv:
    venv = krazy_gym.make_vec_env(env_id, n_envs=n_envs, seed=0)
    if fixed_tasks:
        for index, task in enumerate(venv.env_method("sample_tasks", 1)):
            venv.env_method("set_task", task[0], indices=[index])
    return venv


REGIMES = {"fixed task": True, "new task every reset": False}


def measures() -> dict[str, Measure]:
    table: dict[str, Measure] = {
        "FrozenLake-v1 8x8, gym.make": single_env("FrozenLake-v1"),
        "FrozenLake-v1 8x8, DummyVecEnv x32": vec_env(
            DummyVecEnv([lambda: gym.make("FrozenLake-v1", map_name="8x8")] * 32)
        ),
    }
    try:
        import minigrid  # noqa: F401

        table["MiniGrid-DoorKey-8x8-v0, gym.make"] = single_env("MiniGrid-DoorKey-8x8-v0")
    except ImportError:
        pass
    for env_id in ("KrazyWorld-v0", "KrazyMaze-v0"):
        for regime, fixed in REGIMES.items():
            table[f"{env_id}, gym.make, {regime}"] = single_env(env_id, fixed_task=fixed)
            for n_envs in (64, 1024):
                table[f"{env_id}, batched x{n_envs}, {regime}"] = vec_env(krazy_vec_env(env_id, n_envs, fixed))
    return table


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds; the median is reported")
    args = parser.parse_args(argv)
    table = measures()
    samples: dict[str, list[float]] = {name: [] for name in table}
    for _ in range(args.repeats):
        for name, run in table.items():
            samples[name].append(run(args.steps))
    medians = {name: statistics.median(values) for name, values in samples.items()}
    lake_single = medians["FrozenLake-v1 8x8, gym.make"]
    lake_vec = medians["FrozenLake-v1 8x8, DummyVecEnv x32"]
    print(f"{'env':<58} {'steps/s':>12} {'vs FrozenLake':>14}")
    for name, value in medians.items():
        reference = lake_vec if ("batched" in name or "DummyVecEnv" in name) else lake_single
        print(f"{name:<58} {value:>12,.0f} {value / reference:>13.2f}x")
    print(
        "(batched envs are compared with FrozenLake in DummyVecEnv x32, single envs with one FrozenLake env; "
        f"medians of {args.repeats} rounds of {args.steps} steps)"
    )
    return medians


if __name__ == "__main__":
    main()
