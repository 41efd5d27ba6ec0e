"""Learning check for RL²'s rollout shape: more envs and fewer steps per env must not hurt what RL² learns.

``python -m sb3_meta.rl2.shape_check`` trains RL² on the hidden-arm bandit of the slow learning test
(:mod:`sb3_meta.rl2.bandit_demo`: 8 one-pull episodes per trial, the first 4 explore) with the same number of
env steps per rollout (1,024) in several shapes, from 16 envs x 64 steps to 256 envs x 4 steps, where every
trial (8 steps) spans two rollouts, and prints the held-out explore and exploit returns of each beside the
best memoryless policy's. With ``n_steps`` shorter than a trial, RL² relies on the LSTM state being carried
across rollout boundaries from collection (:class:`~sb3_meta.rl2.buffers.PackedRecurrentRolloutBuffer`); if
that memory were lost the exploit return would fall to the memoryless level.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from sb3_meta.common.envs.bandit import best_memoryless_returns
from sb3_meta.rl2.bandit_demo import (
    BEST_ARM_PROBABILITY,
    EPISODES_PER_TRIAL,
    EXPLORE_EPISODES,
    N_ARMS,
    train_and_evaluate,
)

#: variant name -> overrides of the bandit demo's hyperparameters (all 1,024 env steps per rollout)
SHAPES: dict[str, dict[str, Any]] = {
    "16x64": dict(n_envs=16, n_steps=64),
    "128x8": dict(n_envs=128, n_steps=8),
    "256x4": dict(n_envs=256, n_steps=4),
    "16x64, critic LSTM of its own": dict(
        n_envs=16, n_steps=64, policy_kwargs=dict(lstm_hidden_size=64, net_arch=[64], enable_critic_lstm=True)
    ),
}


def main(argv: Sequence[str] | None = None) -> dict[str, tuple[float, float, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--variants", nargs="+", choices=sorted(SHAPES), default=list(SHAPES))
    parser.add_argument("--timesteps", type=int, default=250_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    results = {}
    for name in args.variants:
        run = train_and_evaluate("MlpLstmPolicy", args.timesteps, args.seed, **SHAPES[name])
        results[name] = (run.explore, run.exploit, run.seconds)
        print(f"{name:<32} explore {run.explore:.3f}  exploit {run.exploit:.3f}  ({run.seconds:.0f} s)", flush=True)
    explore, exploit = best_memoryless_returns(N_ARMS, BEST_ARM_PROBABILITY, EPISODES_PER_TRIAL, EXPLORE_EPISODES)
    print(f"{'best memoryless policy':<32} explore {explore:.3f}  exploit {exploit:.3f}")
    return results


if __name__ == "__main__":
    main()
