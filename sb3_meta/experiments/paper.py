"""Reproduce the experiments of Stadie, Yang et al. (2018): MAML, E-MAML, RL² and E-RL² on Krazy World and
Krazy Maze under the protocol of Appendix C, as CSV and PNG.

    python -m sb3_meta.experiments.paper --budget small --out results/small

Re-running the same command continues unfinished runs from their last checkpoint and skips finished ones.
See sb3_meta/experiments/README.md for the protocol, the budgets and the files written.
"""

from __future__ import annotations

import argparse
import inspect
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_meta.experiments.budgets import ALGORITHMS, BUDGETS, PAPER_ALGORITHMS, PAPER_ENVS, Budget
from sb3_meta.experiments.experiment import ExperimentResult, experiment_runs, report_experiment, run_experiment
from sb3_meta.experiments.hyperparameters import DEFAULT_RANGES
from sb3_meta.experiments.results import ExperimentFileError


def build_parser() -> argparse.ArgumentParser:
    budgets = "; ".join(f"{name}: {budget.description}" for name, budget in BUDGETS.items())
    parser = argparse.ArgumentParser(
        prog="python -m sb3_meta.experiments.paper",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--budget", choices=list(BUDGETS), required=True, help=budgets)
    parser.add_argument("--out", type=Path, required=True, help="experiment folder (created; reused to resume)")
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS), default=list(PAPER_ALGORITHMS))
    parser.add_argument("--envs", nargs="+", default=list(PAPER_ENVS), help="task-distribution env ids")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default: the budget's seeds")
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel, one process each")
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0: the algorithms' choice)")
    parser.add_argument(
        "--hyperparams",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="constructor arguments that replace the budget's in every run, as in rl-zoo3 (e.g. "
        "exploration_weight:1.0 for a λ sweep); recorded in each run.json, use a separate --out per setting; "
        "those that size a meta-iteration only as another shape of the same size (n_envs:256 n_steps:32 for RL²)",
    )
    parser.add_argument(
        "--max-evaluations",
        type=int,
        default=None,
        help="stop each run after this many new evaluations (re-run the command to continue)",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: write evaluations.csv, the figures and summary.md from the runs' files as they stand "
        "(safe while the runs of the same --out train in another process)",
    )
    sampling = parser.add_argument_group(
        "the paper's repetitions (Appendix C): hyperparameters sampled per repetition, in Optuna studies"
    )
    sampling.add_argument(
        "--sample-hyperparameters",
        nargs="?",
        const=DEFAULT_RANGES,
        type=Path,
        metavar="RANGES.yml",
        help=f"sample each repetition's hyperparameters uniformly from these ranges (default file: {DEFAULT_RANGES})",
    )
    sampling.add_argument("--storage", help="Optuna storage URL that every worker joins (default: sqlite in --out)")
    sampling.add_argument("--repetitions", type=int, help="repetitions per env and algorithm (default: 64)")
    sampling.add_argument("--study-name", help="first part of the study names (default: paper)")
    return parser


# Arguments that set how many env steps a meta-iteration takes: the budget's schedule is built from them.
SCHEDULE_KEYS = (
    "n_tasks",
    "n_steps_per_task",
    "envs_per_task",
    "pre_update_episodes",
    "inner_steps",
    "n_envs",
    "n_steps",
)


def parse_overrides(items: Sequence[str], algos: Sequence[str], budget: Budget | None = None) -> dict[str, Any]:
    """``KEY:VALUE`` items as constructor arguments (values read as YAML scalars), checked against ``algos``.

    An argument of :data:`SCHEDULE_KEYS` is accepted only with ``budget`` and only where the env steps of one
    meta-iteration stay the budget's for every algorithm (e.g. ``n_envs:256 n_steps:32`` for RL²'s 64 x 128):
    the schedule of evaluations and checkpoints is built from them.
    """
    overrides: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--hyperparams {item!r}: write KEY:VALUE, e.g. exploration_weight:1.0")
        if key in SCHEDULE_KEYS and budget is None:
            raise ValueError(f"--hyperparams {key}: it sets the budget's schedule; choose another --budget instead")
        for algo in algos:
            if key not in inspect.signature(ALGORITHMS[algo]).parameters:
                raise ValueError(
                    f"--hyperparams {key}: not an argument of {ALGORITHMS[algo].__name__} (--algos {algo})"
                )
        overrides[key] = yaml.safe_load(text)
    keys = [key for key in overrides if key in SCHEDULE_KEYS]
    if budget is not None and keys:
        for algo in algos:
            own, changed = budget.meta_iteration_steps(algo), budget.meta_iteration_steps(algo, overrides)
            if changed != own:
                raise ValueError(
                    f"--hyperparams {' '.join(keys)}: {changed:,} env steps per meta-iteration of {algo} instead "
                    f"of the budget's {own:,}, which sets its schedule; keep the product or choose another --budget"
                )
    return overrides


def _run_sampled(parser: argparse.ArgumentParser, args: argparse.Namespace) -> ExperimentResult:
    """``--sample-hyperparameters``: every input checked (parser error, exit 2) before any run starts."""
    try:
        from sb3_meta.experiments import repetitions
    except ImportError as error:
        parser.error(f"--sample-hyperparameters needs Optuna ({error}): pip install -e '.[zoo]'")
    try:
        plan = repetitions.prepare(
            BUDGETS[args.budget],
            args.out,
            {env: env for env in args.envs},
            args.algos,
            args.sample_hyperparameters,
            args.storage,
            args.study_name or "paper",
            repetitions.PAPER_REPETITIONS if args.repetitions is None else args.repetitions,
        )
    except ValueError as error:
        parser.error(str(error))
    return repetitions.execute(plan, args.workers, args.max_evaluations, args.threads or None)


def print_result(result: ExperimentResult) -> None:
    """The summary and the paths of the files an experiment command wrote."""
    print()
    print(result.summary.read_text())
    print(f"evaluations: {result.csv}")
    for path in result.figures:
        print(f"figure: {path}")


def main(argv: Sequence[str] | None = None) -> ExperimentResult:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers must be at least 1")
    if args.max_evaluations is not None and args.max_evaluations < 1:
        parser.error("--max-evaluations must be at least 1")
    if args.sample_hyperparameters is None:
        given = [flag for flag in ("storage", "repetitions", "study_name") if getattr(args, flag) is not None]
        if given:
            parser.error(f"--{given[0].replace('_', '-')} needs --sample-hyperparameters")
    elif args.seeds is not None:
        parser.error("--seeds: with --sample-hyperparameters, repetition k has seed k: use --repetitions")
    if args.hyperparams and args.sample_hyperparameters is not None:
        parser.error("--hyperparams: with --sample-hyperparameters, put the values in the ranges file")
    if args.report_only and args.sample_hyperparameters is not None:
        parser.error("--report-only: the repetitions' reports are written by every run of --sample-hyperparameters")
    try:
        overrides = parse_overrides(args.hyperparams, args.algos, BUDGETS[args.budget])
    except ValueError as error:
        parser.error(str(error))
    import krazy_gym  # noqa: F401  (registers the ids)

    try:
        if args.sample_hyperparameters is not None:
            result = _run_sampled(parser, args)
        else:
            common: dict[str, Any] = {
                "envs": {env: env for env in args.envs},
                "algos": args.algos,
                "seeds": args.seeds,
                "overrides": overrides,
            }
            estimate = args.budget != "tiny"
            if args.report_only:
                runs = experiment_runs(BUDGETS[args.budget], args.out, **common)
                result = report_experiment(runs, estimate_full_scale=estimate)
            else:
                result = run_experiment(
                    BUDGETS[args.budget],
                    args.out,
                    workers=args.workers,
                    max_evaluations=args.max_evaluations,
                    threads=args.threads or None,
                    estimate_full_scale=estimate,
                    **common,
                )
    except ExperimentFileError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    print_result(result)
    return result


if __name__ == "__main__":
    main()
