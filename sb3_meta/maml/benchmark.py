"""Meta-training speed: EMAML against SB3's PPO on the same env, MAML with the linear baseline's two fits, and the
README's code with and without a thread setting, each measured in one run.

    python -m sb3_meta.maml.benchmark                      # every regime, once
    python -m sb3_meta.maml.benchmark --repeats 3          # medians of three runs of each
    python -m sb3_meta.maml.benchmark --regimes ppo        # only EMAML vs PPO
    python -m sb3_meta.maml.benchmark --regimes ppo --ppo-n-steps 256 --ppo-batch-size 64   # PPO's rollout 8x shorter
    python -m sb3_meta.maml.benchmark --regimes baseline --repeats 3   # the linear baseline's fit, before and after

``ppo``: EMAML on KrazyWorld-v0 (32 tasks x 500 steps, 1 inner step) against PPO with SB3's default
hyperparameters and ``MlpPolicy`` on the same batched env with the same number of parallel envs
(``n_tasks * envs_per_task``), both with ``--threads`` torch threads (the caller's count restored after each).
EMAML's env steps count pre- and post-update sampling, as ``num_timesteps`` does; the time split is summed over
the timed meta-iterations (one warm-up iteration is not timed); PPO's rate is ``num_timesteps`` over the whole
``learn()``. Rates are given per wall-clock second and per CPU-second of the process (less sensitive to other
jobs on a shared machine); the ratio is reported for both.

``baseline``: MAML at the paper experiment's full-budget settings (32 tasks x 8 episodes of 128 steps, pre and
post) on each of ``--baseline-envs``, with the linear baseline's fit as it is (the ``[steps, steps]`` system for
batches with fewer steps than features) and through the normal equations (``LinearFeatureBaseline.kernel_form``
off, the code before), alternating ``--repeats`` times, ``--iterations`` timed meta-iterations each; env steps per
CPU-second, medians and their ratio.

``threads``: the root README's code block (EMAML and ERL2 on KrazyWorld-v0: ``learn``, ``held_out_tasks``,
``adapt``, ``estimate_meta_gradient``, ``evaluate_meta_policy``), at ``--readme-timesteps`` env steps per
``learn``, in fresh processes: as written (torch's default thread count) and with ``torch.set_num_threads(1)``
first, alternating; the figure is the ratio of their median wall-clock times.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_meta.common.baselines import LinearFeatureBaseline
from sb3_meta.common.env_util import make_task_vec_env
from sb3_meta.common.threads import torch_threads
from sb3_meta.maml.emaml import EMAML
from sb3_meta.maml.maml import MAML
from sb3_meta.maml.training import TIMED_SECTIONS

SPLIT = TIMED_SECTIONS


class _SumWriter(KVWriter):
    """Sums the per-iteration ``time/*_s`` entries that MAML logs."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(SPLIT, 0.0)

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        for key in SPLIT:
            self.totals[key] += float(key_values.get(f"time/{key}_s", 0.0))


def time_emaml(
    env_id: str,
    n_tasks: int,
    n_steps_per_task: int,
    envs_per_task: int,
    iterations: int,
    seed: int,
    threads: int | None = None,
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
        n_threads=threads,
    )
    per_iteration = n_tasks * (n_steps_per_task // envs_per_task) * envs_per_task * 2
    model.learn(per_iteration)  # warm-up, not timed
    writer = _SumWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    start_steps, start, cpu_start = model.num_timesteps, time.perf_counter(), time.process_time()
    model.learn(iterations * per_iteration, reset_num_timesteps=False)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    steps = model.num_timesteps - start_steps
    result = {"steps": float(steps), "seconds": elapsed, "steps_per_s": steps / elapsed, "steps_per_cpu_s": steps / cpu}
    result.update({f"{key}_s": writer.totals[key] for key in SPLIT})
    result["other_s"] = elapsed - sum(writer.totals.values())
    return result


def time_ppo(
    env_id: str,
    n_envs: int,
    timesteps: int | None,
    seed: int,
    n_steps: int | None = None,
    threads: int | None = None,
    batch_size: int | None = None,
) -> dict[str, float]:
    """PPO's env steps per second; ``n_steps`` shrinks the rollout (``batch_size``: SB3's minibatch, default the
    whole rollout when ``n_steps`` is given, else SB3's 64)."""
    venv = make_task_vec_env(env_id, n_envs, seed=seed)
    kwargs: dict[str, Any] = {} if n_steps is None else {"n_steps": n_steps, "batch_size": n_steps * n_envs}
    if batch_size is not None:
        kwargs["batch_size"] = batch_size
    model = PPO("MlpPolicy", venv, seed=seed, **kwargs)
    timesteps = model.n_steps * n_envs if timesteps is None else timesteps
    with torch_threads(threads):
        start, cpu_start = time.perf_counter(), time.process_time()
        model.learn(timesteps)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    steps = float(model.num_timesteps)
    return {"steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed, "steps_per_cpu_s": steps / cpu}


README_BLOCK = """
from sb3_meta import EMAML, ERL2, evaluate_meta_policy

model = EMAML("MlpPolicy", "KrazyWorld-v0", seed=0)
model.learn(total_timesteps=TIMESTEPS)
tasks = model.held_out_tasks()
adapted = model.adapt(tasks[0])
grad = model.estimate_meta_gradient()
report = evaluate_meta_policy(model, tasks)

rl2 = ERL2("MlpLstmPolicy", "KrazyWorld-v0", episodes_per_trial=5, explore_episodes=3, seed=0)
rl2.learn(total_timesteps=TIMESTEPS // 16)
report = evaluate_meta_policy(rl2, tasks)
"""


def time_readme_block(timesteps: int, one_thread: bool) -> float:
    """Wall-clock seconds of the README's code block (``learn`` at ``timesteps`` for EMAML, a 16th of it for the
    slower ERL2) in a fresh process, as written or after ``torch.set_num_threads(1)``; imports not timed."""
    setting = "torch.set_num_threads(1)\n" if one_thread else ""
    code = (
        "import time, torch\nimport sb3_meta\n"
        + setting
        + "start = time.perf_counter()\n"
        + README_BLOCK.replace("TIMESTEPS", str(timesteps))
        + "print('seconds', time.perf_counter() - start)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    lines = [line for line in result.stdout.splitlines() if line.startswith("seconds ")]
    if result.returncode != 0 or not lines:
        raise RuntimeError(f"the README block failed: {result.stderr[-2000:]}")
    return float(lines[-1].split()[1])


def time_maml_paper_budget(env_id: str, iterations: int, seed: int, kernel_form: bool, threads: int | None) -> float:
    """Env steps per CPU-second of MAML at the paper experiment's full-budget settings on ``env_id``, with
    :attr:`LinearFeatureBaseline.kernel_form` set to ``kernel_form`` for the run (restored afterwards)."""
    from sb3_meta.experiments.budgets import BUDGETS  # the experiment's settings (imports every algorithm)

    budget = BUDGETS["full"]
    steps = budget.meta_iteration_steps("maml")
    previous = LinearFeatureBaseline.kernel_form
    LinearFeatureBaseline.kernel_form = kernel_form
    try:
        model = MAML("MlpPolicy", env_id, seed=seed, n_threads=threads, **budget.hyperparameters("maml"))
        model.learn(steps)  # warm-up, not timed
        cpu = time.process_time()
        model.learn(iterations * steps, reset_num_timesteps=False)
        return iterations * steps / (time.process_time() - cpu)
    finally:
        LinearFeatureBaseline.kernel_form = previous


def _baseline_regime(args: argparse.Namespace) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for env_id in args.baseline_envs:
        rates: dict[str, list[float]] = {"normal equations": [], "as is": []}
        for repeat in range(args.repeats):
            for variant in ("normal equations", "as is") if repeat % 2 == 0 else ("as is", "normal equations"):
                rate = time_maml_paper_budget(env_id, args.iterations, args.seed, variant == "as is", args.threads)
                rates[variant].append(rate)
                print(f"  {env_id} MAML, baseline fit {variant:<16} run {repeat + 1}: {rate:,.0f} env steps per CPU-s")
        medians = {variant: statistics.median(values) for variant, values in rates.items()}
        ratio = medians["as is"] / medians["normal equations"]
        print(
            f"{env_id}: MAML at the paper's full-budget settings, median {medians['as is']:,.0f} env steps per "
            f"CPU-s with the fit as is, {medians['normal equations']:,.0f} with the normal equations: {ratio:.2f}x"
        )
        result[env_id] = {"rates": rates, "medians": medians, "ratio": ratio}
    return result


def _ppo_regime(args: argparse.Namespace) -> dict[str, Any]:
    n_envs = args.n_tasks * args.envs_per_task
    print(
        f"{args.env}: EMAML {args.n_tasks} tasks x {args.n_steps_per_task} steps ({args.envs_per_task} envs per task, "
        f"1 inner step) vs PPO MlpPolicy defaults (n_steps {args.ppo_n_steps or 2048}, batch_size "
        f"{args.ppo_batch_size or ('whole rollout' if args.ppo_n_steps else 64)}), {n_envs} parallel envs, "
        f"{args.threads} torch thread(s)"
    )
    emaml_runs, ppo_runs = [], []
    for repeat in range(args.repeats):
        emaml = time_emaml(
            args.env,
            args.n_tasks,
            args.n_steps_per_task,
            args.envs_per_task,
            args.iterations,
            args.seed + repeat,
            args.threads,
        )
        split = ", ".join(f"{key} {emaml[f'{key}_s'] / emaml['seconds']:.0%}" for key in (*SPLIT, "other"))
        print(
            f"  EMAML run {repeat + 1}: {emaml['steps_per_s']:,.0f} env steps/s, "
            f"{emaml['steps_per_cpu_s']:,.0f} per CPU-s ({split})"
        )
        ppo = time_ppo(
            args.env,
            n_envs,
            args.ppo_timesteps,
            args.seed + repeat,
            args.ppo_n_steps,
            args.threads,
            args.ppo_batch_size,
        )
        print(
            f"  PPO   run {repeat + 1}: {ppo['steps_per_s']:,.0f} env steps/s, "
            f"{ppo['steps_per_cpu_s']:,.0f} per CPU-s ({ppo['steps']:.0f} steps)"
        )
        emaml_runs.append(emaml)
        ppo_runs.append(ppo)
    result: dict[str, Any] = {"emaml_runs": emaml_runs, "ppo_runs": ppo_runs}
    for key in ("steps_per_s", "steps_per_cpu_s"):
        result[f"emaml_{key}"] = statistics.median(run[key] for run in emaml_runs)
        result[f"ppo_{key}"] = statistics.median(run[key] for run in ppo_runs)
    result["ratio"] = result["emaml_steps_per_s"] / result["ppo_steps_per_s"]
    result["cpu_ratio"] = result["emaml_steps_per_cpu_s"] / result["ppo_steps_per_cpu_s"]
    print(
        f"median: EMAML {result['emaml_steps_per_s']:,.0f} env steps/s, PPO {result['ppo_steps_per_s']:,.0f} "
        f"env steps/s, ratio {result['ratio']:.2f}x; per CPU-second {result['emaml_steps_per_cpu_s']:,.0f} vs "
        f"{result['ppo_steps_per_cpu_s']:,.0f}, ratio {result['cpu_ratio']:.2f}x"
    )
    return result


def _threads_regime(args: argparse.Namespace) -> dict[str, Any]:
    print(
        f"README code block (EMAML learn {args.readme_timesteps:,}, ERL2 learn {args.readme_timesteps // 16:,} env "
        f"steps), fresh processes: as written (torch's {th.get_num_threads()} threads) vs torch.set_num_threads(1)"
    )
    runs: dict[str, list[float]] = {"as_written": [], "one_thread": []}
    for repeat in range(args.repeats):
        order = ("as_written", "one_thread") if repeat % 2 == 0 else ("one_thread", "as_written")
        for variant in order:
            seconds = time_readme_block(args.readme_timesteps, one_thread=variant == "one_thread")
            runs[variant].append(seconds)
            print(f"  run {repeat + 1} {variant:<10}: {seconds:.1f} s", flush=True)
    result: dict[str, Any] = {f"{variant}_runs": seconds for variant, seconds in runs.items()}
    result.update({f"{variant}_s": statistics.median(seconds) for variant, seconds in runs.items()})
    result["slowdown"] = result["as_written_s"] / result["one_thread_s"]
    print(
        f"median: as written {result['as_written_s']:.1f} s, one thread {result['one_thread_s']:.1f} s, "
        f"as written / one thread {result['slowdown']:.2f}x"
    )
    return result


def run(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--regimes", nargs="+", choices=["ppo", "baseline", "threads"], default=["ppo", "baseline", "threads"]
    )
    parser.add_argument(
        "--baseline-envs", nargs="+", default=["KrazyWorld-v0", "KrazyMaze-v0"], help="env ids of the baseline regime"
    )
    parser.add_argument("--env", default="KrazyWorld-v0")
    parser.add_argument("--n-tasks", type=int, default=32)
    parser.add_argument("--n-steps-per-task", type=int, default=500)
    parser.add_argument("--envs-per-task", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=5, help="timed EMAML meta-iterations")
    parser.add_argument("--ppo-timesteps", type=int, default=None, help="default: one full PPO rollout")
    parser.add_argument(
        "--ppo-n-steps",
        type=int,
        default=None,
        help="PPO's n_steps (default SB3's 2048); with it the minibatch is the "
        "whole rollout unless --ppo-batch-size is given",
    )
    parser.add_argument(
        "--ppo-batch-size",
        type=int,
        default=None,
        help="PPO's minibatch: 64 (SB3's) keeps the default's gradient steps per env step at a smaller --ppo-n-steps",
    )
    parser.add_argument("--readme-timesteps", type=int, default=64_000, help="EMAML's learn() in the README block")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads for EMAML and PPO (ppo regime)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    result: dict[str, Any] = {}
    if "ppo" in args.regimes:
        result.update(_ppo_regime(args))
    if "baseline" in args.regimes:
        result["baseline"] = _baseline_regime(args)
    if "threads" in args.regimes:
        result["threads"] = _threads_regime(args)
    return result


if __name__ == "__main__":
    run()
