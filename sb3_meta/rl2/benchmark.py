"""Training speed of RL2 against its old code path and stock sb3-contrib RecurrentPPO, same env, same settings.

Run ``python -m sb3_meta.rl2.benchmark`` (``--help`` for the options). Three learners train on identical trial
envs, built afresh per run with the same seed:

- ``RecurrentPPO``: stock sb3-contrib, its own policy (per-step LSTM loop in training);
- ``RL2 (old path)``: RL2 with its fast paths off, i.e. the code before the padding-free pass and the fused
  collection step (one-call LSTM over sb3-contrib's padded minibatches, sb3-contrib's collection, SB3's Adam
  rather than the fused one), and the task
  envs drawing one task per ``sample_tasks(1)`` (``prefetch = 1``: the same tasks, drawn as before
  ``TaskEnv.sample_tasks`` drew ahead);
- ``RL2``: RL2 as it is (packed minibatches, fused collection).

Each run times a whole ``learn()`` (rollouts and updates, no evaluation) and reports env steps per CPU-second
of the process (``time.process_time``: on a loaded machine it counts the time this process ran, not the time
it waited) and per wall-clock second, and the CPU microseconds per env step of its two parts: collection (env
steps, the policy's steps, the buffer) and update (the PPO epochs). Runs alternate between the learners,
``--repeats`` times, and the medians are compared, in one process. ``--config experiment`` is the paper
experiment's RL² configuration (32 envs x 256 steps, batch 2,048, LSTM 64, 2 epochs, on KrazyWorld-v0) as it
was when the speed issue measured it; the experiment now runs RL2's own shape, 64 x 128 (``--rl2-shape 64 128``
gives RL2 that shape).

``--evaluation`` times RL²'s evaluation instead: ``--trials-per-task`` trials of each of the env's 64 held-out
tasks (the experiment's 10 by default) in 64 trial envs, by the previous loop (batches of 64 trials, each
until its longest trial ends, with ``predict``) and by the current one (a queue of trials in the sub-envs,
with the policy's fused step), alternating, CPU time. ``--checkpoint model.zip`` evaluates a trained RL2 or
ERL2 (trial lengths depend on the policy); without it an untrained RL2 with an LSTM of 64.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnvWrapper

import krazy_gym  # noqa: F401  (registers the Krazy World ids)
from sb3_meta.common.wrappers import TrialWrapper, make_trial_vec_env
from sb3_meta.rl2.evaluation import EVAL_TRIAL_SEED, run_trials
from sb3_meta.rl2.rl2 import ERL2, RL2

LEARNERS = ("RecurrentPPO", "RL2 (old path)", "RL2")

#: the paper experiment's RL² settings (as in sb3_meta.experiments.budgets at the time of writing), except the
#: critic: linear here, the shared LSTM there since (``--critic shared`` measures that; about 5 % slower)
EXPERIMENT: dict[str, Any] = dict(
    n_envs=32,
    n_steps=256,
    batch_size=2048,
    n_epochs=2,
    learning_rate=1e-3,
    gamma=0.99,
    gae_lambda=0.997,
    ent_coef=1e-3,
    max_grad_norm=1.0,
    lstm_hidden_size=64,
    critic="none",
    timesteps=3 * 32 * 256,
    vec_env="batched",
)
#: RecurrentPPO's own defaults, 8 envs of 5-episode trials (the first benchmark's setting)
STOCK: dict[str, Any] = dict(
    n_envs=8, n_steps=128, batch_size=128, n_epochs=10, lstm_hidden_size=256, critic="own", timesteps=2048
)
CRITICS: dict[str, dict[str, bool]] = {
    "own": dict(enable_critic_lstm=True),
    "shared": dict(shared_lstm=True, enable_critic_lstm=False),
    "none": dict(enable_critic_lstm=False),
}


class _OldPathRL2(RL2):
    """RL2 with its padding-free pass and fused collection off: the code path before them."""

    _fast_paths: ClassVar[bool] = False


def _trial_vec_env(env_id: str, n_envs: int, episodes_per_trial: int, seed: int, vec_env: str) -> Any:
    if vec_env == "batched":  # what RL2 builds from an id: krazy_gym's batched env under a VecTrialWrapper
        return make_trial_vec_env(env_id, n_envs, episodes_per_trial, seed=seed)
    return make_vec_env(lambda: TrialWrapper(gym.make(env_id), episodes_per_trial), n_envs=n_envs, seed=seed)


def _draw_one_task_at_a_time(venv: Any) -> None:
    """The task envs under ``venv`` draw no tasks ahead in ``sample_tasks`` (as before they did)."""
    inner = venv.venv if hasattr(venv, "venv") else venv
    for env in getattr(inner, "envs", []):
        env.unwrapped.prefetch = 1


def _time_parts(model: Any, seconds: dict[str, float]) -> None:
    """Add the CPU seconds of ``model``'s rollouts and updates to ``seconds["collection"]`` and
    ``seconds["update"]`` (instance attributes over the methods that ``OnPolicyAlgorithm.learn`` calls)."""
    for part, name in (("collection", "collect_rollouts"), ("update", "train")):
        method = getattr(model, name)

        def timed(*args: Any, _method: Any = method, _part: str = part, **kwargs: Any) -> Any:
            start = time.process_time()
            try:
                return _method(*args, **kwargs)
            finally:
                seconds[_part] += time.process_time() - start

        setattr(model, name, timed)


def time_learn(
    learner: str, env_id: str, timesteps: int, episodes_per_trial: int, seed: int, vec_env: str, **hyper: Any
) -> tuple[float, float, dict[str, float]]:
    """Env steps per CPU-second and per wall-clock second of one ``learn(timesteps)`` of ``learner``, and the
    CPU microseconds per env step of its two parts: ``collection`` (rollouts: env steps, the policy's steps, the
    buffer) and ``update`` (the PPO epochs)."""
    venv = _trial_vec_env(env_id, hyper.pop("n_envs"), episodes_per_trial, seed, vec_env)
    if learner == "RecurrentPPO":
        model: RecurrentPPO = RecurrentPPO("MlpLstmPolicy", venv, seed=seed, **hyper)
    else:
        cls = RL2 if learner == "RL2" else _OldPathRL2
        if cls is _OldPathRL2:
            _draw_one_task_at_a_time(venv)
        explore = min(3, episodes_per_trial - 1)
        model = cls(
            "MlpLstmPolicy",
            venv,
            episodes_per_trial=episodes_per_trial,
            explore_episodes=explore,
            eval_freq=0,
            seed=seed,
            **hyper,
        )
    seconds = {"collection": 0.0, "update": 0.0}
    _time_parts(model, seconds)
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(timesteps)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    steps = model.num_timesteps
    return steps / cpu, steps / wall, {part: 1e6 * spent / steps for part, spent in seconds.items()}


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
    critic: str = "own",
    learners: Sequence[str] = LEARNERS,
    vec_env: str = "dummy",
    rl2_shape: tuple[int, int] | None = None,
    threads: int | None = 1,
    seed: int = 0,
    verbose: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    """Alternate timed runs of ``learners``; return their rates per run, the medians and the ratios to RL2.

    ``critic`` is ``"own"`` (a critic LSTM), ``"shared"`` (the critic reads the actor's LSTM) or ``"none"``
    (a linear critic); ``rl2_shape`` = ``(n_envs, n_steps)`` gives the ``RL2`` learner another rollout shape
    than the others (same steps per run); ``extra`` goes to all constructors (``learning_rate``, ...).
    ``threads`` sets torch's intra-op threads for the rest of the process (``None`` leaves them; raising the
    count again in one process breaks batched ``torch.linalg.solve`` with torch 2.13, so it is not restored).
    """
    if threads is not None:
        th.set_num_threads(threads)
    if critic not in CRITICS:
        raise ValueError(f"critic must be one of {sorted(CRITICS)}, got {critic!r}")
    if not learners or any(name not in LEARNERS for name in learners):
        raise ValueError(f"learners must be among {LEARNERS}, got {learners!r}")
    hyper = dict(
        n_envs=n_envs,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        policy_kwargs=dict(lstm_hidden_size=lstm_hidden_size, **CRITICS[critic]),
        **extra,
    )
    cpu_rates: dict[str, list[float]] = {name: [] for name in learners}
    wall_rates: dict[str, list[float]] = {name: [] for name in learners}
    parts: dict[str, dict[str, list[float]]] = {name: {"collection": [], "update": []} for name in learners}
    for repeat in range(repeats):
        order = list(learners) if repeat % 2 == 0 else list(reversed(learners))
        for learner in order:
            settings = dict(hyper)
            if learner == "RL2" and rl2_shape is not None:
                settings.update(n_envs=rl2_shape[0], n_steps=rl2_shape[1])
            cpu, wall, micros = time_learn(learner, env_id, timesteps, episodes_per_trial, seed, vec_env, **settings)
            cpu_rates[learner].append(cpu)
            wall_rates[learner].append(wall)
            for part, value in micros.items():
                parts[learner][part].append(value)
            if verbose:
                print(
                    f"run {repeat + 1}/{repeats}  {learner:<15} {cpu:9.0f} env steps/CPU-s {wall:9.0f} env steps/s"
                    f"  (collection {micros['collection']:.1f} µs, update {micros['update']:.1f} µs per env step)",
                    flush=True,
                )
    medians = {name: statistics.median(values) for name, values in cpu_rates.items()}
    result: dict[str, Any] = {
        "env_id": env_id,
        "rates": cpu_rates,
        "wall_rates": wall_rates,
        "medians": medians,
        "wall_medians": {name: statistics.median(values) for name, values in wall_rates.items()},
        # CPU microseconds per env step of each part, medians over the runs
        "micros_per_step": {
            name: {part: statistics.median(values) for part, values in by_part.items()}
            for name, by_part in parts.items()
        },
        "hyperparameters": {**hyper, "episodes_per_trial": episodes_per_trial, "timesteps": timesteps},
        "rl2_shape": rl2_shape,
    }
    if "RL2" in medians:
        result["speedup"] = {name: medians["RL2"] / rate for name, rate in medians.items() if name != "RL2"}
        result["minutes_per_25M"] = 25e6 / medians["RL2"] / 60
    if verbose:
        setup = f"{n_envs} envs x {n_steps} steps, batch {batch_size}, {n_epochs} epochs, LSTM {lstm_hidden_size}"
        print(f"\n{env_id} ({vec_env} vec env), {setup}, critic {critic}; {timesteps} steps per run, {repeats} runs")
        if rl2_shape is not None:
            print(f"RL2 with {rl2_shape[0]} envs x {rl2_shape[1]} steps")
        for name, rate in medians.items():
            micros = result["micros_per_step"][name]
            print(
                f"median {name:<15} {rate:9.0f} env steps/CPU-s: {1e6 / rate:.1f} µs per env step, of which "
                f"collection {micros['collection']:.1f}, update {micros['update']:.1f}"
            )
        for name, ratio in result.get("speedup", {}).items():
            print(f"RL2 / {name}: {ratio:.2f}x (ratio of medians)")
        if "RecurrentPPO" in medians:  # the budget of the speed issue's target, to set beside RL2's parts above
            print(f"15x RecurrentPPO: at most {1e6 / (15 * medians['RecurrentPPO']):.1f} µs per env step in all")
        if "minutes_per_25M" in result:
            print(f"RL2: 25M env steps in {result['minutes_per_25M']:.1f} CPU-minutes")
    return result


def run_evaluation_benchmark(
    env_id: str = "KrazyWorld-v0",
    checkpoint: str | None = None,
    algo: str = "rl2",
    trials_per_task: int = 10,
    repeats: int = 3,
    n_envs: int = 64,
    threads: int | None = 1,
    seed: int = 0,
    verbose: bool = True,
) -> dict[str, Any]:
    """CPU seconds of one evaluation (every held-out task, ``trials_per_task`` trials each) by the previous
    loop and by the current one, alternating ``repeats`` times; the ratio of the medians. ``checkpoint`` is a
    saved model of ``algo`` (``rl2`` or ``erl2``) trained on ``env_id``."""
    if threads is not None:
        th.set_num_threads(threads)
    if checkpoint is not None:
        model = (ERL2 if algo == "erl2" else RL2).load(checkpoint, env=env_id, device="cpu")
    else:
        model = RL2("MlpLstmPolicy", env_id, seed=seed, eval_freq=0, policy_kwargs=dict(lstm_hidden_size=64))
    tasks = [task for task in model.held_out_tasks() for _ in range(trials_per_task)]  # evaluate_meta_policy's order
    venv = model._eval_env(n_envs)
    seconds: dict[str, list[float]] = {"previous": [], "current": []}
    steps: dict[str, int] = {}
    for repeat in range(repeats):
        for loop in ("previous", "current") if repeat % 2 == 0 else ("current", "previous"):
            counted = _StepCounter(venv)
            model._fast_paths = loop == "current"  # type: ignore[misc]  # the instance's, for this run
            cpu = time.process_time()
            run_trials(model, counted, tasks, seed=EVAL_TRIAL_SEED, queue=loop == "current")
            seconds[loop].append(time.process_time() - cpu)
            steps[loop] = counted.steps
            if verbose:
                print(f"run {repeat + 1}/{repeats}  {loop:<8} loop {seconds[loop][-1]:7.2f} CPU-s", flush=True)
    del model._fast_paths  # back to the class's
    medians = {loop: statistics.median(values) for loop, values in seconds.items()}
    result = {
        "seconds": seconds,
        "medians": medians,
        "speedup": medians["previous"] / medians["current"],
        "vec_steps": steps,
        "trials": len(tasks),
    }
    if verbose:
        print(
            f"\n{len(tasks)} trials in {n_envs} envs: previous loop {medians['previous']:.2f} CPU-s "
            f"({steps['previous']} steps of the VecEnv), current {medians['current']:.2f} CPU-s "
            f"({steps['current']} steps): {result['speedup']:.2f}x (ratio of medians)"
        )
    return result


class _StepCounter(VecEnvWrapper):
    """Counts the steps of the ``VecEnv`` it wraps (``set_next_task`` reaches the trial wrapper inside)."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.steps = 0

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        self.steps += 1
        return self.venv.step_wait()


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument(
        "--config",
        choices=("stock", "experiment"),
        default="stock",
        help="preset: RecurrentPPO's defaults (stock) or the paper experiment's RL² settings (experiment)",
    )
    parser.add_argument("--env", default="KrazyWorld-v0", help="a task-distribution env id")
    parser.add_argument("--timesteps", type=int, help="env steps per timed learn()")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes-per-trial", type=int, default=5)
    parser.add_argument("--n-envs", type=int)
    parser.add_argument("--n-steps", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--n-epochs", type=int)
    parser.add_argument("--lstm-hidden-size", type=int)
    parser.add_argument("--critic", choices=sorted(CRITICS), help="critic: own LSTM, shared LSTM, or none")
    parser.add_argument("--learners", nargs="+", choices=LEARNERS, default=list(LEARNERS))
    parser.add_argument("--vec-env", choices=("dummy", "batched"), help="DummyVecEnv or krazy_gym's batched env")
    parser.add_argument(
        "--rl2-shape", type=int, nargs=2, metavar=("N_ENVS", "N_STEPS"), help="another rollout shape for RL2 only"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluation", action="store_true", help="time the evaluation loop instead of learn()")
    parser.add_argument("--checkpoint", help="with --evaluation: a saved model to evaluate")
    parser.add_argument("--algo", choices=("rl2", "erl2"), default="rl2", help="with --checkpoint: its class")
    parser.add_argument("--trials-per-task", type=int, default=10, help="with --evaluation: trials per task")
    args = parser.parse_args(argv)
    if args.evaluation:
        return run_evaluation_benchmark(
            args.env, args.checkpoint, args.algo, args.trials_per_task, args.repeats, threads=args.threads or None
        )
    settings: dict[str, Any] = dict(EXPERIMENT if args.config == "experiment" else STOCK)
    settings.setdefault("vec_env", "dummy")
    for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "lstm_hidden_size", "critic", "vec_env"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    return run_benchmark(
        env_id=args.env,
        repeats=args.repeats,
        episodes_per_trial=args.episodes_per_trial,
        learners=args.learners,
        rl2_shape=tuple(args.rl2_shape) if args.rl2_shape else None,
        threads=args.threads or None,
        seed=args.seed,
        **settings,
    )


if __name__ == "__main__":
    main()
