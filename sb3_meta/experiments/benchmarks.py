"""The standard meta-RL task distributions under the paper command's machinery: resumable runs, CSV, figures.

    python -m sb3_meta.experiments.benchmarks --suite navigation --budget full --out results/benchmarks/navigation

Each suite names its envs and its budgets (:data:`SUITES`); a budget's ``full`` size is the published one of the
suite's reference. Re-running the same command continues unfinished runs from their last checkpoint and skips
finished ones. See sb3_meta/experiments/README.md ("Benchmarks") for the suites, their sources and the files.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_meta.experiments.budgets import ALGORITHMS
from sb3_meta.experiments.experiment import ExperimentResult, experiment_runs, report_experiment, run_experiment
from sb3_meta.experiments.paper import parse_overrides, print_result
from sb3_meta.experiments.results import ExperimentFileError
from sb3_meta.experiments.suites import SUITES, Suite

__all__ = ["SUITES", "Suite", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_meta.experiments.benchmarks",
        description=(__doc__ or "").split("\n\n")[0],
        epilog="\n".join(
            f"{name}: {', '.join(suite.envs)} ({suite.source}); budgets: "
            + "; ".join(f"{b}: {budget.description}" for b, budget in suite.budgets.items())
            for name, suite in SUITES.items()
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--suite", choices=list(SUITES), required=True, help="the task distributions to run")
    parser.add_argument("--budget", choices=["tiny", "small", "full"], required=True, help="see below")
    parser.add_argument("--out", type=Path, required=True, help="experiment folder (created; reused to resume)")
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS), default=None, help="default: the suite's")
    parser.add_argument("--envs", nargs="+", default=None, help="a subset of the suite's env ids")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default: the budget's seeds")
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel, one process each")
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0: the algorithms' choice)")
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="as in the paper command")
    parser.add_argument(
        "--max-evaluations", type=int, default=None, help="stop each run after this many new evaluations"
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: write evaluations.csv, the figures and summary.md from the runs' files as they stand "
        "(safe while the runs of the same --out train in another process)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> ExperimentResult:
    parser = build_parser()
    args = parser.parse_args(argv)
    suite = SUITES[args.suite]
    if args.budget not in suite.budgets:
        parser.error(f"--budget {args.budget}: suite {args.suite} has {', '.join(suite.budgets)}")
    envs = list(suite.envs if args.envs is None else args.envs)
    outside = [env for env in envs if env not in suite.envs]
    if outside:
        parser.error(f"--envs {' '.join(outside)}: not in suite {args.suite} ({', '.join(suite.envs)})")
    algos = list(suite.algos if args.algos is None else args.algos)
    if args.workers < 1:
        parser.error("--workers must be at least 1")
    if args.max_evaluations is not None and args.max_evaluations < 1:
        parser.error("--max-evaluations must be at least 1")
    budget = suite.budgets[args.budget]
    try:
        overrides = parse_overrides(args.hyperparams, algos, budget)
    except ValueError as error:
        parser.error(str(error))
    missing = suite.missing_extra()
    if missing:
        parser.error(f"suite {args.suite} needs the {suite.extra!r} package: {missing}")
    try:
        common: dict[str, Any] = {
            "envs": {env: env for env in envs},
            "algos": algos,
            "seeds": args.seeds,
            "overrides": overrides,
            "held_out_kwargs": suite.held_out_kwargs,
        }
        if args.report_only:
            result = report_experiment(experiment_runs(budget, args.out, **common))
        else:
            result = run_experiment(
                budget,
                args.out,
                workers=args.workers,
                max_evaluations=args.max_evaluations,
                threads=args.threads or None,
                **common,
            )
    except ExperimentFileError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    print_result(result)
    return result


if __name__ == "__main__":
    main()
