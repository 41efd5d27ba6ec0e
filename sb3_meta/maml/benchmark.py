"""End-to-end meta-training speed of EMAML against SB3's PPO on the same env, in one run.

    python -m sb3_meta.maml.benchmark                      # KrazyWorld-v0, 32 tasks x 500 steps, 1 inner step
    python -m sb3_meta.maml.benchmark --repeats 3          # medians of three runs of each

EMAML's env steps per second count pre- and post-update sampling, as ``num_timesteps`` does; the time split
is summed over the timed meta-iterations (one warm-up iteration is not timed). PPO runs with SB3's default
hyperparameters and ``MlpPolicy`` on the same batched env with the same number of parallel envs
(``n_tasks * envs_per_task``); its rate is ``num_timesteps`` over the whole ``learn()``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_meta.common.env_util import make_task_vec_env
from sb3_meta.maml.emaml import EMAML

SPLIT = ("sampling", "inner_update", "meta_update")


class _SumWriter(KVWriter):
    """Sums the per-iteration ``time/*_s`` entries that MAML logs."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(SPLIT, 0.0)

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        for key in SPLIT:
            self.totals[key] += float(key_values.get(f"time/{key}_s", 0.0))


def time_emaml(
    env_id: str, n_tasks: int, n_steps_per_task: int, envs_per_task: int, iterations: int, seed: int
) -> dict[str, float]:
    model = EMAML(
        "MlpPolicy",
        env_id,
        n_tasks=n_tasks,
        n_steps_per_task=n_steps_per_task,
        envs_per_task=envs_per_task,
        inner_steps=1,
        eval_freq=0,
        seed=seed,
    )
    per_iteration = n_tasks * (n_steps_per_task // envs_per_task) * envs_per_task * 2
    model.learn(per_iteration)  # warm-up, not timed
    writer = _SumWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    start_steps, start = model.num_timesteps, time.perf_counter()
    model.learn(iterations * per_iteration, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    steps = model.num_timesteps - start_steps
    result = {"steps": float(steps), "seconds": elapsed, "steps_per_s": steps / elapsed}
    result.update({f"{key}_s": writer.totals[key] for key in SPLIT})
    result["other_s"] = elapsed - sum(writer.totals.values())
    return result


def time_ppo(
    env_id: str, n_envs: int, timesteps: int | None, seed: int, n_steps: int | None = None
) -> dict[str, float]:
    venv = make_task_vec_env(env_id, n_envs, seed=seed)
    kwargs: dict[str, Any] = {} if n_steps is None else {"n_steps": n_steps, "batch_size": n_steps * n_envs}
    model = PPO("MlpPolicy", venv, seed=seed, **kwargs)
    timesteps = model.n_steps * n_envs if timesteps is None else timesteps
    start = time.perf_counter()
    model.learn(timesteps)
    elapsed = time.perf_counter() - start
    return {"steps": float(model.num_timesteps), "seconds": elapsed, "steps_per_s": model.num_timesteps / elapsed}


def run(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="KrazyWorld-v0")
    parser.add_argument("--n-tasks", type=int, default=32)
    parser.add_argument("--n-steps-per-task", type=int, default=500)
    parser.add_argument("--envs-per-task", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=5, help="timed EMAML meta-iterations")
    parser.add_argument("--ppo-timesteps", type=int, default=None, help="default: one full PPO rollout")
    parser.add_argument("--ppo-n-steps", type=int, default=None, help="only to shrink the test run")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, for both algorithms")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    n_envs = args.n_tasks * args.envs_per_task
    print(
        f"{args.env}: EMAML {args.n_tasks} tasks x {args.n_steps_per_task} steps ({args.envs_per_task} envs per task, "
        f"1 inner step) vs PPO MlpPolicy defaults, {n_envs} parallel envs, {args.threads} torch thread(s)"
    )
    emaml_runs, ppo_runs = [], []
    for repeat in range(args.repeats):
        emaml = time_emaml(
            args.env, args.n_tasks, args.n_steps_per_task, args.envs_per_task, args.iterations, args.seed + repeat
        )
        split = ", ".join(f"{key} {emaml[f'{key}_s'] / emaml['seconds']:.0%}" for key in (*SPLIT, "other"))
        print(f"  EMAML run {repeat + 1}: {emaml['steps_per_s']:,.0f} env steps/s ({split})")
        ppo = time_ppo(args.env, n_envs, args.ppo_timesteps, args.seed + repeat, args.ppo_n_steps)
        print(f"  PPO   run {repeat + 1}: {ppo['steps_per_s']:,.0f} env steps/s ({ppo['steps']:.0f} steps)")
        emaml_runs.append(emaml)
        ppo_runs.append(ppo)
    result: dict[str, Any] = {
        "emaml_steps_per_s": statistics.median(run["steps_per_s"] for run in emaml_runs),
        "ppo_steps_per_s": statistics.median(run["steps_per_s"] for run in ppo_runs),
        "emaml_runs": emaml_runs,
        "ppo_runs": ppo_runs,
    }
    result["ratio"] = result["emaml_steps_per_s"] / result["ppo_steps_per_s"]
    print(
        f"median: EMAML {result['emaml_steps_per_s']:,.0f} env steps/s, PPO {result['ppo_steps_per_s']:,.0f} "
        f"env steps/s, ratio {result['ratio']:.2f}x"
    )
    return result


if __name__ == "__main__":
    run()
