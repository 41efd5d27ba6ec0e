"""The measurement behind the MAML family's experiment budget: meta-trained MAML against its untrained control.

    python -m sb3_meta.experiments.control_check --inner-lr 0.5 --seeds 0 1 2
    python -m sb3_meta.experiments.control_check --learn-inner-lr scalar --inner-lr 0.01 --seeds 0

Each seed meta-trains ``MAML`` on KrazyWorld-v0 with 32 tasks a meta-iteration and ``--episodes`` pre-update
episodes per task, then evaluates it on the 64 held-out tasks of ``TEST_TASK_SEED`` (``--trials`` adaptations
per task) with its controls; the last lines give the means over seeds with 95 % stratified-bootstrap intervals,
the meta-learning gain and the probability of improvement. README.md here ("Why this configuration") reports
what these commands printed.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from sb3_meta.experiments.statistics import Estimate


def main(argv: Sequence[str] | None = None) -> dict[str, Estimate]:
    parser = argparse.ArgumentParser(prog="python -m sb3_meta.experiments.control_check", description=__doc__)
    parser.add_argument("--env", default="KrazyWorld-v0")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=1_600_000, help="meta-training env steps per seed")
    parser.add_argument("--episodes", type=int, default=8, help="pre_update_episodes")
    parser.add_argument("--episode-steps", type=int, default=16, help="steps per sub-env of a batch")
    parser.add_argument("--inner-lr", type=float, default=0.5)
    parser.add_argument("--learn-inner-lr", choices=["scalar", "tensor", "parameter"], default=None)
    parser.add_argument("--trials", type=int, default=4, help="adaptations per held-out task")
    args = parser.parse_args(argv)

    import torch as th

    import krazy_gym  # noqa: F401  (registers the ids)
    from sb3_meta import MAML, evaluate_meta_policy
    from sb3_meta.experiments.protocol import held_out_tasks
    from sb3_meta.experiments.statistics import interval_estimate, mean, paired_gain, probability_of_improvement

    th.set_num_threads(1)
    tasks = held_out_tasks(args.env, 64)
    adapted, control = [], []
    for seed in args.seeds:
        model = MAML(
            "MlpPolicy",
            args.env,
            n_tasks=32,
            pre_update_episodes=args.episodes,
            n_steps_per_task=args.episodes * args.episode_steps,
            inner_lr=args.inner_lr,
            learn_inner_lr=args.learn_inner_lr or False,
            learning_rate=1e-3,
            ent_coef=1e-3,
            max_grad_norm=1.0,
            eval_freq=0,
            seed=seed,
        )
        model.learn(args.steps)
        report = evaluate_meta_policy(model, tasks, trials_per_task=args.trials, controls=True)
        assert report.untrained is not None and report.random_returns is not None
        adapted.append(report.adapted_returns)
        control.append(report.untrained.adapted_returns)
        lr = model.inner_lr_values.detach().mean().item() if model.inner_lr_values is not None else args.inner_lr
        print(
            f"seed {seed}: before {report.before_returns.mean():.3f}  after adaptation {adapted[-1].mean():.3f}  "
            f"untrained control {control[-1].mean():.3f}  random {report.random_returns.mean():.3f}  "
            f"inner lr {lr:.4f}",
            flush=True,
        )
    scores, controls = np.array(adapted), np.array(control)
    result = {
        "after_adaptation": interval_estimate(mean, scores),
        "untrained_control": interval_estimate(mean, controls),
        "gain": paired_gain(scores, controls),
        "probability_of_improvement": interval_estimate(probability_of_improvement, scores, controls),
    }
    for name, estimate in result.items():
        print(f"{name}: {estimate}")
    return result


if __name__ == "__main__":
    main()
