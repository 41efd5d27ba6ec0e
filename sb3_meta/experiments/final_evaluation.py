"""A closer final evaluation of an experiment's finished runs.

    python -m sb3_meta.experiments.final_evaluation --out results/paper --trials 10

The learning curves evaluate each run with the budget's trials per held-out task (one for the MAML family under
``--budget full``), so a single final score moves by about ±0.03 goals per episode on Krazy World. This command
evaluates the last checkpoint of every finished run in ``--out``, and its untrained control, with ``--trials``
independent trials per held-out task (the same 64 tasks; MAML family: fresh pre-update samples and a fresh inner
step per trial; RL² family: whole trials), and writes

- ``final_task_returns.csv``: one row per (run, policy, task), the columns of ``task_returns.csv`` plus ``trials``;
- ``final_evaluations.csv``: one row per run, the columns of ``evaluations.csv`` (means over the tasks);
- ``final_summary.md``: per (env, algorithm) over the finished runs: the return after adaptation (mean ± std
  over seeds), the untrained control's, the meta-learning gain with its stratified-bootstrap 95 % interval, the
  interquartile means and, on Krazy World, the fraction of tile types visited (the README's tables come from it).

:mod:`sb3_meta.experiments.verdicts` decides the final-score claims from these files where they exist. Runs
already in them with the same ``--trials`` are skipped, so the command resumes; another ``--trials`` is refused.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_meta.common.evaluation import evaluate_meta_policy
from sb3_meta.experiments.budgets import ALGORITHMS, FAMILIES
from sb3_meta.experiments.experiment import final_score_matrices
from sb3_meta.experiments.figures import LABELS
from sb3_meta.experiments.protocol import (
    Log,
    _load_checkpoint,
    evaluation_row,
    held_out_env,
    held_out_tasks,
    task_rows,
)
from sb3_meta.experiments.results import (
    EVALUATION_COLUMNS,
    FINAL_EVALUATIONS_FILE,
    FINAL_TASK_COLUMNS,
    FINAL_TASKS_FILE,
    ExperimentFileError,
    Row,
    append_row,
    append_rows,
    atomic_write,
    read_json,
    read_rows,
)
from sb3_meta.experiments.statistics import iqm, mean_std, paired_gain

#: the table of the final evaluation (:func:`final_summary_markdown`)
FINAL_SUMMARY_FILE = "final_summary.md"


def finished_runs(out: Path) -> list[tuple[Path, dict[str, Any]]]:
    """``(folder, config)`` of every finished run in the experiment folder ``out``."""
    runs = []
    for state_path in sorted(out.glob("runs/*/*/seed_*/run.json")):
        state = read_json(state_path)
        if state is not None and state.get("finished") and isinstance(state.get("config"), dict):
            runs.append((state_path.parent, state["config"]))
    return runs


def evaluate_finished_runs(out: Path, trials: int, log: Log = print) -> list[Row]:
    """Evaluate every finished run of ``out`` not yet in its final files; return every final task row."""
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"--trials must be a positive integer, got {trials!r}")
    tasks_path, evaluations_path = out / FINAL_TASKS_FILE, out / FINAL_EVALUATIONS_FILE
    done = read_rows(tasks_path, FINAL_TASK_COLUMNS)
    other = sorted({int(row["trials"]) for row in done} - {trials})
    if other:
        raise ExperimentFileError(
            f"{tasks_path} holds final evaluations with {other[0]} trials per task, not {trials}: pass --trials "
            f"{other[0]} to continue it, or delete {tasks_path} and {evaluations_path} to start again"
        )
    evaluated = {(row["env"], row["algo"], int(row["seed"])) for row in done}
    for folder, config in finished_runs(out):
        env_name, algo, seed = config.get("env"), config.get("algo"), config.get("seed")
        if algo not in ALGORITHMS or not isinstance(env_name, str) or not isinstance(seed, int):
            raise ExperimentFileError(f"{folder / 'run.json'} is not a run of the paper command: delete {folder}")
        if (env_name, algo, seed) in evaluated:
            continue
        model = _load_checkpoint(ALGORITHMS[algo], folder / "model.zip", env_name, folder)
        test_env = held_out_env(env_name, config.get("held_out_kwargs"))  # e.g. Meta-World's test split
        tasks = held_out_tasks(test_env, int(config["n_test_tasks"]), int(config["test_task_seed"]))
        report = evaluate_meta_policy(model, tasks, trials_per_task=trials, controls=True)
        assert report.untrained is not None
        last = read_rows(folder / "evaluations.csv", EVALUATION_COLUMNS)[-1]
        run = {"env": env_name, "algo": algo, "seed": seed, "evaluation": last["evaluation"]}
        steps = int(model.num_timesteps)
        new = [
            {**run, "env_steps": steps, **row, "trials": trials}
            for policy, part in (("trained", report), ("untrained", report.untrained))
            for row in task_rows(part, policy)
        ]
        row = {**run, "env_steps": steps, "meta_updates": last["meta_updates"], **evaluation_row(model, tasks, report)}
        row["wall_time_s"] = last["wall_time_s"]
        append_rows(tasks_path, new, FINAL_TASK_COLUMNS)  # the per-task rows first: they decide "done"
        append_row(evaluations_path, row, EVALUATION_COLUMNS)
        what = "post-update" if FAMILIES[algo] == "maml" else "exploit"
        log(
            f"[{env_name} {algo} seed {seed}] {steps:,} env steps, {trials} trials per task: {what} return "
            f"{row['adapted_return']:.3f} (untrained control {row['untrained_return']:.3f})"
        )
    return read_rows(tasks_path, FINAL_TASK_COLUMNS)


def final_summary_markdown(task_rows: Sequence[Row], evaluation_rows: Sequence[Row], reps: int = 2000) -> str:
    """``final_summary.md``: one table row per (env, algorithm) of the final task rows, algorithms in the
    figures' order; the gain is :func:`~sb3_meta.experiments.statistics.paired_gain` over (seed, task)."""
    matrices = final_score_matrices(task_rows)
    tiles = {(row["env"], row["algo"], int(row["seed"])): row["tile_types_visited"] for row in evaluation_rows}
    trials = "/".join(str(n) for n in sorted({int(row["trials"]) for row in task_rows})) or "-"
    lines = [
        f"Final evaluation ({trials} trials per held-out task) of the last checkpoint of every finished run: return",
        "after adaptation (MAML family: post-update; RL² family: exploit episodes), mean ± std over seeds; the",
        "untrained control after the same adaptation; the meta-learning gain (mean over seed x task of the",
        "difference, stratified-bootstrap 95 % interval); interquartile means over seed x task; on Krazy World the",
        "fraction of tile types visited after adaptation (mean ± std over seeds).",
        "",
        "| env | algorithm | seeds | after adaptation | untrained control | meta-learning gain | IQM after / control "
        "| tile types visited |",
        "|---|---|---|---|---|---|---|---|",
    ]
    order = {algo: index for index, algo in enumerate(LABELS)}
    for env, algo in sorted(matrices, key=lambda pair: (pair[0], order.get(pair[1], len(order)), pair[1])):
        matrix = matrices[(env, algo)]
        trained, control, seeds = matrix["trained"], matrix["untrained"], matrix["seeds"].tolist()
        gain = paired_gain(trained, control, reps=reps)
        visited = [tiles.get((env, algo, seed)) for seed in seeds]
        shown = [float(value) for value in visited if value is not None and np.isfinite(value)]
        lines.append(
            f"| {env} | {LABELS.get(algo, algo)} | {len(seeds)} | {mean_std(trained.mean(axis=1))} | "
            f"{control.mean():.3f} | {gain} | {iqm(trained):.3f} / {iqm(control):.3f} | "
            f"{mean_std(shown) if len(shown) == len(seeds) else ''} |"
        )
    return "\n".join(lines) + "\n"


def write_final_summary(out: Path) -> Path:
    """Write ``final_summary.md`` in ``out`` from its final evaluation files (atomically)."""
    task_rows = read_rows(out / FINAL_TASKS_FILE, FINAL_TASK_COLUMNS)
    text = final_summary_markdown(task_rows, read_rows(out / FINAL_EVALUATIONS_FILE, EVALUATION_COLUMNS))
    path = out / FINAL_SUMMARY_FILE
    atomic_write(path, lambda file: file.write(text))
    return path


def main(argv: Sequence[str] | None = None) -> list[Row]:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_meta.experiments.final_evaluation",
        description=(__doc__ or "").split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True, help="experiment folder of the paper command")
    parser.add_argument("--trials", type=int, default=10, help="independent trials per held-out task")
    args = parser.parse_args(argv)
    if not (args.out / "runs").is_dir():
        parser.error(f"{args.out} holds no runs: run python -m sb3_meta.experiments.paper --out {args.out} first")
    if args.trials < 1:
        parser.error("--trials must be at least 1")

    try:
        rows = evaluate_finished_runs(args.out, args.trials)
        write_final_summary(args.out)
        return rows
    except ExperimentFileError as error:
        print(f"error: {error}")
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
