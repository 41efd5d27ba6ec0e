"""Training speed of RL2 against stock sb3-contrib RecurrentPPO, same hyperparameters, same TrialWrapper env.

Run ``python -m sb3_meta.rl2.benchmark`` (``--help`` for the options). Both algorithms train on identical
``DummyVecEnv`` s of ``Monitor(TrialWrapper(gym.make(env_id)))``, built afresh per run with the same seed;
each run times a whole ``learn()`` (rollouts and updates) and reports env steps per second. Runs alternate
between the two algorithms, ``--repeats`` times, and the medians are compared, in one process, so that the
ratio holds on a machine whose load changes.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env

import krazy_gym  # noqa: F401  (registers the Krazy World ids)
from sb3_meta.common.wrappers import TrialWrapper
from sb3_meta.rl2.rl2 import RL2


def _trial_vec_env(env_id: str, n_envs: int, episodes_per_trial: int, seed: int) -> Any:
    return make_vec_env(lambda: TrialWrapper(gym.make(env_id), episodes_per_trial), n_envs=n_envs, seed=seed)


def time_learn(algorithm: str, env_id: str, timesteps: int, episodes_per_trial: int, seed: int, **hyper: Any) -> float:
    """Env steps per second of one ``learn(timesteps)`` of ``"RL2"`` or ``"RecurrentPPO"`` from scratch."""
    venv = _trial_vec_env(env_id, hyper.pop("n_envs"), episodes_per_trial, seed)
    if algorithm == "RL2":
        explore = min(3, episodes_per_trial - 1)
        model: RecurrentPPO = RL2(
            "MlpLstmPolicy",
            venv,
            episodes_per_trial=episodes_per_trial,
            explore_episodes=explore,
            eval_freq=0,
            seed=seed,
            **hyper,
        )
    else:
        model = RecurrentPPO("MlpLstmPolicy", venv, seed=seed, **hyper)
    start = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def run_benchmark(
    env_id: str = "KrazyWorld-v0",
    timesteps: int = 2048,
    repeats: int = 3,
    episodes_per_trial: int = 5,
    n_envs: int = 8,
    n_steps: int = 128,
    batch_size: int = 128,
    n_epochs: int = 10,
    lstm_hidden_size: int = 256,
    threads: int | None = 1,
    seed: int = 0,
    verbose: bool = True,
) -> dict[str, Any]:
    """Alternate timed runs of RecurrentPPO and RL2; return their steps/s per run, medians and the ratio.

    The defaults are RecurrentPPO's own hyperparameters (``n_steps=128``, ``batch_size=128``, ``n_epochs=10``,
    LSTM of 256 units) and 8 envs of 5-episode trials. ``threads`` sets torch's intra-op threads for both, for
    the rest of the process (``None`` leaves them; raising the count again in one process breaks batched
    ``torch.linalg.solve`` with torch 2.13, so it is not restored).
    """
    if threads is not None:
        th.set_num_threads(threads)
    hyper = dict(
        n_envs=n_envs,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        policy_kwargs=dict(lstm_hidden_size=lstm_hidden_size),
    )
    rates: dict[str, list[float]] = {"RecurrentPPO": [], "RL2": []}
    for repeat in range(repeats):
        order = ("RecurrentPPO", "RL2") if repeat % 2 == 0 else ("RL2", "RecurrentPPO")
        for algorithm in order:
            rate = time_learn(algorithm, env_id, timesteps, episodes_per_trial, seed, **dict(hyper))
            rates[algorithm].append(rate)
            if verbose:
                print(f"run {repeat + 1}/{repeats}  {algorithm:<12}  {rate:9.1f} env steps/s", flush=True)
    medians = {name: statistics.median(values) for name, values in rates.items()}
    result = {
        "env_id": env_id,
        "rates": rates,
        "medians": medians,
        "speedup": medians["RL2"] / medians["RecurrentPPO"],
        "hyperparameters": {**hyper, "episodes_per_trial": episodes_per_trial, "timesteps": timesteps},
    }
    if verbose:
        setup = f"{n_envs} envs x {episodes_per_trial}-episode trials, {timesteps} steps per run, {repeats} runs"
        print(f"\n{env_id}, {setup}")
        print(f"median RecurrentPPO {medians['RecurrentPPO']:.1f} env steps/s")
        print(f"median RL2          {medians['RL2']:.1f} env steps/s")
        print(f"speedup (ratio of medians) {result['speedup']:.2f}x")
    return result


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--env", default="KrazyWorld-v0", help="a task-distribution env id")
    parser.add_argument("--timesteps", type=int, default=2048, help="env steps per timed learn()")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes-per-trial", type=int, default=5)
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--n-steps", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--n-epochs", type=int, default=10)
    parser.add_argument("--lstm-hidden-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    return run_benchmark(
        env_id=args.env,
        timesteps=args.timesteps,
        repeats=args.repeats,
        episodes_per_trial=args.episodes_per_trial,
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        lstm_hidden_size=args.lstm_hidden_size,
        threads=args.threads or None,
        seed=args.seed,
    )


if __name__ == "__main__":
    main()
