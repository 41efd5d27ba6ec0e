"""A whole experiment: every (env, algorithm, seed) run, the random agent, the merged CSV, figures and summary."""

from __future__ import annotations

import multiprocessing
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_meta.common.type_aliases import EnvSpec
from sb3_meta.experiments.budgets import BUDGETS, FAMILIES, Budget
from sb3_meta.experiments.figures import LABELS, make_figures
from sb3_meta.experiments.lock import with_experiment_lock
from sb3_meta.experiments.protocol import Log, Run, held_out_tasks, random_agent
from sb3_meta.experiments.results import (
    EVALUATION_COLUMNS,
    RANDOM_AGENT_COLUMNS,
    TASK_COLUMNS,
    ExperimentFileError,
    Row,
    atomic_write,
    read_rows,
    write_rows,
)
from sb3_meta.experiments.statistics import (
    interval_estimate,
    iqm,
    mean_std,
    paired_gain,
    probability_of_improvement,
)

#: env steps of one run of ``--budget full`` (the paper's scale), for the wall-time estimate
FULL_SCALE_STEPS = 25_000_000


@dataclass
class ExperimentResult:
    """What :func:`run_experiment` wrote: every evaluation row, the random agent per env, the files."""

    rows: list[Row]
    random: dict[str, Row]
    figures: list[Path]
    csv: Path
    summary: Path
    unfinished: list[str] = field(default_factory=list)


def random_agent_rows(envs: Mapping[str, EnvSpec], budget: Budget, out: Path, log: Log = print) -> dict[str, Row]:
    """The random agent on each env's held-out tasks, measured once and kept in ``random_agent.csv`` (its
    per-task returns in ``random_agent_tasks.csv``)."""
    path, tasks_path = out / "random_agent.csv", out / "random_agent_tasks.csv"
    known = {row["env"]: row for row in read_rows(path, RANDOM_AGENT_COLUMNS)}
    per_task: dict[str, list[Row]] = {}
    for task_row in read_rows(tasks_path, TASK_COLUMNS):
        per_task.setdefault(task_row["env"], []).append(task_row)
    result: dict[str, Row] = {}
    for name, env in envs.items():
        row = known.get(name)
        if (
            row is None
            or (row["n_test_tasks"], row["episodes_per_task"]) != (budget.n_test_tasks, budget.random_episodes)
            or len(per_task.get(name, [])) != budget.n_test_tasks
        ):
            tasks = held_out_tasks(env, budget.n_test_tasks)
            row = {"env": name, **random_agent(env, tasks, budget.random_episodes)}
            per_task[name] = [
                {"env": name, "policy": "random", "evaluation": 0, "env_steps": 0, "task": index, **values}
                for index, value in enumerate(row.pop("task_returns"))
                for values in [{"before_return": float(value), "adapted_return": float(value)}]
            ]
            log(f"[{name}] random agent on the {len(tasks)} held-out tasks: return {row['return_mean']:.3f}")
        known[name] = result[name] = row
    write_rows(path, known.values(), RANDOM_AGENT_COLUMNS)
    write_rows(tasks_path, [task for rows in per_task.values() for task in rows], TASK_COLUMNS)
    return result


def _execute(run: Run, max_evaluations: int | None, threads: int | None) -> list[Row]:
    _set_threads(threads)
    return run.execute(max_evaluations=max_evaluations)


def _set_threads(threads: int | None) -> None:
    # Not restored afterwards: with torch 2.13 on CPU, raising the thread count again in the same process
    # breaks batched torch.linalg.solve (the linear baseline's), with an MKL "SLASWP" error.
    if threads is not None:
        import torch as th

        th.set_num_threads(threads)


@with_experiment_lock("out")
def run_experiment(
    budget: Budget,
    out: Path,
    envs: Mapping[str, EnvSpec],
    algos: Sequence[str],
    seeds: Sequence[int] | None = None,
    workers: int = 1,
    max_evaluations: int | None = None,
    threads: int | None = None,
    estimate_full_scale: bool = False,
    overrides: Mapping[str, Any] | None = None,
    log: Log = print,
    held_out_kwargs: Mapping[str, Any] | None = None,
) -> ExperimentResult:
    """Run (or resume) every run of the experiment, then write ``evaluations.csv``, the figures and
    ``summary.md`` in ``out``.

    :param envs: env name -> registered id or callable making one env of the task-distribution protocol
        (callables need ``workers=1``: they are not sent to other processes)
    :param seeds: the seeds (default: the budget's)
    :param workers: runs in parallel, each in its own process
    :param max_evaluations: stop each run after this many new evaluations (re-run to continue)
    :param threads: torch threads per run; ``None``: the algorithms' own choice during training (one on CPU for
        these small networks, see ``n_threads``). A count, without workers, sets the calling process's count and
        leaves it so
    :param estimate_full_scale: add to ``summary.md`` the wall time of ``--budget full`` extrapolated from the
        measured speed
    :param overrides: constructor arguments that replace the budget's in every run (``--hyperparams``)
    :param held_out_kwargs: keyword arguments that make each env id's held-out test env (default: the env
        itself; a suite's :attr:`~sb3_meta.experiments.suites.Suite.held_out_kwargs`, e.g. Meta-World's test split)
    """
    out.mkdir(parents=True, exist_ok=True)
    runs = experiment_runs(budget, out, envs, algos, seeds, overrides, held_out_kwargs)
    finished = [run.check() for run in runs]  # a foreign or damaged folder stops everything before any work
    random = random_agent_rows({run.env_name: run.held_out_env for run in runs}, budget, out, log)
    todo = [run for run, done in zip(runs, finished, strict=True) if not done]
    # The RL² family is the slower one: start it first so that parallel workers end together.
    todo.sort(key=lambda run: FAMILIES[run.algo] != "rl2")
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already finished; budget {budget.name!r}: {budget.description}")
    if workers > 1 and len(todo) > 1:
        if any(not isinstance(run.env, str) for run in todo):
            raise ValueError("workers > 1 needs registered env ids (a callable env cannot be sent to a worker)")
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(_execute, run, max_evaluations, threads) for run in todo]
            try:
                for future in futures:
                    future.result()
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
    else:
        _set_threads(threads)
        for run in todo:
            run.execute(max_evaluations=max_evaluations, log=log)
    runs = runs + other_runs(out, budget, runs, overrides, log, held_out_kwargs)
    return write_reports(runs, random, budget, out, estimate_full_scale)


def experiment_runs(
    budget: Budget,
    out: Path,
    envs: Mapping[str, EnvSpec],
    algos: Sequence[str],
    seeds: Sequence[int] | None = None,
    overrides: Mapping[str, Any] | None = None,
    held_out_kwargs: Mapping[str, Any] | None = None,
) -> list[Run]:
    """Every (env, algorithm, seed) run of an experiment (arguments as :func:`run_experiment`'s), each one's
    settings checked by its algorithm: one it refuses raises
    :class:`~sb3_meta.experiments.results.ExperimentSettingsError` before any run starts."""
    runs = [
        Run(env, name, algo, seed, budget, out, overrides, held_out_kwargs)
        for name, env in envs.items()
        for algo in algos
        for seed in (budget.seeds if seeds is None else seeds)
    ]
    for run in runs:
        run.check_settings()
    return runs


def report_experiment(runs: Sequence[Run], estimate_full_scale: bool = False, log: Log = print) -> ExperimentResult:
    """The reports of :func:`run_experiment` (``evaluations.csv``, the figures, ``summary.md``) for the runs of
    one experiment (:func:`experiment_runs`) from their files as they stand, training nothing (``--report-only``).
    It takes no lock, so it is safe while the same runs train in another process: every file it reads is replaced
    atomically by their writers."""
    out, budget = runs[0].out, runs[0].budget
    if not out.is_dir():
        raise ExperimentFileError(f"{out} does not exist: --report-only reads the runs of an earlier --out")
    for run in runs:
        run.check()  # a run made with other settings stops the report with its message
    random = random_agent_rows({run.env_name: run.held_out_env for run in runs}, budget, out, log)
    runs = [*runs, *other_runs(out, budget, runs, runs[0].overrides, log, runs[0].held_out_kwargs)]
    return write_reports(runs, random, budget, out, estimate_full_scale)


def write_reports(
    runs: Sequence[Run], random: dict[str, Row], budget: Budget, out: Path, estimate_full_scale: bool = False
) -> ExperimentResult:
    """``evaluations.csv``, ``task_returns.csv``, the figures and ``summary.md`` from the runs' own files, as
    they stand (unfinished runs included, listed at the end of the summary)."""
    rows = [row for run in runs for row in run.rows()]
    task_rows = [row for run in runs for row in run.task_rows()]
    csv_path = out / "evaluations.csv"
    write_rows(csv_path, rows, EVALUATION_COLUMNS)
    write_rows(out / "task_returns.csv", task_rows, TASK_COLUMNS)
    figures = make_figures(rows, random, out, task_rows)
    unfinished = [run.label for run in runs if not run.check()]
    summary = out / "summary.md"
    text = summary_markdown(rows, random, budget, unfinished, estimate_full_scale, task_rows)
    atomic_write(summary, lambda file: file.write(text))
    return ExperimentResult(rows, random, figures, csv_path, summary, unfinished)


def other_runs(
    out: Path,
    budget: Budget,
    named: Sequence[Run],
    overrides: Mapping[str, Any] | None,
    log: Log = print,
    held_out_kwargs: Mapping[str, Any] | None = None,
) -> list[Run]:
    """The runs in ``out`` on the named envs that this call did not name but that share its settings (another
    call's seeds or algorithms): the merged files cover every such run, whichever call writes them last."""
    known = {run.folder for run in named}
    envs = {run.env_name for run in named}
    found = []
    for state in sorted(out.glob("runs/*/*/seed_*/run.json")):
        folder = state.parent
        if folder in known:
            continue
        env_name, algo, seed = folder.parent.parent.name, folder.parent.name, folder.name.removeprefix("seed_")
        if env_name not in envs or algo not in FAMILIES or not seed.isdigit():
            continue
        run = Run(env_name, env_name, algo, int(seed), budget, out, overrides, held_out_kwargs)
        try:
            run.check()
        except ExperimentFileError:
            log(f"[{run.label}] made with other settings: left out of the merged files")
            continue
        found.append(run)
    return found


def final_rows(rows: Sequence[Row]) -> dict[tuple[str, str], list[Row]]:
    """The last evaluation of each run, grouped by (env, algorithm)."""
    last: dict[tuple[str, str, int], Row] = {}
    for row in rows:
        key = (row["env"], row["algo"], row["seed"])
        if key not in last or row["env_steps"] > last[key]["env_steps"]:
            last[key] = row
    envs = list(dict.fromkeys(row["env"] for row in rows))
    order = list(LABELS)
    grouped: dict[tuple[str, str], list[Row]] = {}
    for key in sorted(last, key=lambda k: (envs.index(k[0]), order.index(k[1]) if k[1] in order else 99, k[2])):
        grouped.setdefault(key[:2], []).append(last[key])
    return grouped


def final_score_matrices(task_rows: Sequence[Row]) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """Per (env, algorithm), the score matrices ``[seeds, tasks]`` of the runs' last evaluation: ``trained``
    (return after adaptation) and ``untrained`` (the control's, at its own last evaluation: a run evaluates it
    at its evaluation 0 only, the final evaluation beside the trained policy; row ``i`` belongs to the same run
    as row ``i`` of ``trained``), and ``seeds`` (those runs' seeds). Runs without a control, or whose tasks differ from
    the others', are left out."""
    runs: dict[tuple[str, str, int], dict[tuple[str, int], dict[int, float]]] = {}
    for row in task_rows:
        if row["policy"] in ("trained", "untrained"):
            key = (row["env"], row["algo"], int(row["seed"]))
            evaluation = runs.setdefault(key, {}).setdefault((row["policy"], int(row["evaluation"])), {})
            evaluation[int(row["task"])] = float(row["adapted_return"])
    grouped: dict[tuple[str, str], dict[str, list[dict[int, float]]]] = {}
    seeds: dict[tuple[str, str], list[int]] = {}
    for (env, algo, seed), evaluations in sorted(runs.items()):
        last: dict[str, int] = {}  # each policy's last evaluation
        for policy, index in evaluations:
            last[policy] = max(index, last.get(policy, index))
        if set(last) != {"trained", "untrained"}:
            continue
        group = grouped.setdefault((env, algo), {"trained": [], "untrained": []})
        for policy, index in last.items():
            group[policy].append(evaluations[(policy, index)])
        seeds.setdefault((env, algo), []).append(seed)
    matrices: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for pair, group in grouped.items():
        tasks = sorted(group["trained"][0])
        if all(sorted(scores) == tasks for scores in group["trained"] + group["untrained"]):
            matrices[pair] = {
                policy: np.array([[scores[task] for task in tasks] for scores in per_run])
                for policy, per_run in group.items()
            }
            matrices[pair]["seeds"] = np.array(seeds[pair])
    return matrices


def statistics_markdown(task_rows: Sequence[Row], random: Mapping[str, Row], reps: int = 2000) -> list[str]:
    """The meta-learning gain over the untrained control and every pairwise comparison of algorithms on the
    same env, with the interquartile mean over (seed, task), stratified-bootstrap 95 % intervals and the
    probability of improvement (Agarwal et al. 2021), from the runs' last evaluation."""
    matrices = final_score_matrices(task_rows)
    if not matrices:
        return []
    lines = [
        "",
        "## Meta-learning gain over the untrained control",
        "",
        "Scores of the last evaluation per held-out task and seed (score matrix seeds x tasks). IQM: interquartile",
        "mean over all (seed, task) scores; [ ]: 95 % stratified-bootstrap interval (seeds resampled within each",
        f"task, {reps} replicates). Untrained control: the same architecture, untrained (the run's seed), after the",
        "same adaptation. Gain: mean over (seed, task) of the return after adaptation minus the control's on the",
        "same task. P(> control): probability that the trained run scores above the control on a task.",
        "",
        "| env | algorithm | seeds | after adaptation, IQM | untrained control, IQM | random agent | gain | "
        "P(> control) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (env, algo), matrix in matrices.items():
        trained, untrained = matrix["trained"], matrix["untrained"]
        gain = paired_gain(trained, untrained, reps=reps)
        improvement = interval_estimate(probability_of_improvement, trained, untrained, reps=reps)
        random_value = random.get(env, {}).get("return_mean", np.nan)
        lines.append(
            f"| {env} | {LABELS.get(algo, algo)} | {trained.shape[0]} | {interval_estimate(iqm, trained, reps=reps)} "
            f"| {interval_estimate(iqm, untrained, reps=reps)} | {random_value:.3f} | {gain}"
            f"{' (excludes 0)' if trained.shape[0] > 1 and gain.excludes(0.0) else ''} | {improvement} |"
        )
    pairs = [
        (env, a, b)
        for env in dict.fromkeys(env for env, _ in matrices)
        for a in LABELS
        for b in LABELS
        if list(LABELS).index(a) > list(LABELS).index(b) and (env, a) in matrices and (env, b) in matrices
    ]
    if pairs:
        lines += [
            "",
            "## Comparisons between algorithms",
            "",
            "Return after adaptation at the last evaluation; IQM difference with its stratified-bootstrap interval",
            "(each algorithm's seeds resampled on their own) and P(A > B), the probability of improvement.",
            "",
            "| env | A | B | IQM A | IQM B | IQM A - IQM B | P(A > B) |",
            "|---|---|---|---|---|---|---|",
        ]
        for env, a, b in pairs:
            x, y = matrices[(env, a)]["trained"], matrices[(env, b)]["trained"]
            difference = interval_estimate(lambda u, v: iqm(u) - iqm(v), x, y, reps=reps)
            improvement = interval_estimate(probability_of_improvement, x, y, reps=reps)
            lines.append(
                f"| {env} | {LABELS[a]} | {LABELS[b]} | {iqm(x):.3f} | {iqm(y):.3f} | {difference} | {improvement} |"
            )
    return lines


def summary_markdown(
    rows: Sequence[Row],
    random: Mapping[str, Row],
    budget: Budget,
    unfinished: list[str],
    estimate_full_scale: bool = False,
    task_rows: Sequence[Row] = (),
) -> str:
    """The results table (final post-adaptation / exploit return, mean ± std over seeds, and the untrained
    control), the statistics of :func:`statistics_markdown` when the per-task rows are given, the measured speed
    and, optionally, the wall time of the full budget extrapolated from it."""
    lines = [
        f"# Results, budget `{budget.name}`",
        "",
        "Final return after adaptation on the held-out tasks (MAML family: after one VPG step; RL² family: mean of",
        "the exploit episodes of a trial), mean ± standard deviation over seeds; before adaptation (pre-update /",
        "explore episodes) and the gap beside it. The random agent plays the same held-out tasks.",
        "",
        "| env | algorithm | seeds | env steps | after adaptation | before adaptation | gap | untrained control |",
        "|---|---|---|---|---|---|---|---|",
    ]
    grouped = final_rows(rows)
    for env in dict.fromkeys([*(env for env, _ in grouped), *random]):
        for (row_env, algo), finals in grouped.items():
            if row_env != env:
                continue
            before = [r["pre_update_return"] if FAMILIES[algo] == "maml" else r["explore_return"] for r in finals]
            steps = int(np.mean([r["env_steps"] for r in finals]))
            lines.append(
                f"| {env} | {LABELS.get(algo, algo)} | {len(finals)} | {steps:,} | "
                f"{mean_std([r['adapted_return'] for r in finals])} | {mean_std(before)} | "
                f"{mean_std([r['gap'] for r in finals])} | {mean_std([r['untrained_return'] for r in finals])} |"
            )
        if env in random:
            value = f"{random[env]['return_mean']:.3f}"
            lines.append(f"| {env} | random agent | - | 0 | {value} | {value} | 0 | - |")
    lines += statistics_markdown(task_rows, random)
    lines += ["", "## Speed", ""]
    lines += [
        "Env steps per second of each run (training and evaluations, from `wall_time_s`)"
        + (
            f", and the wall time of one run of {FULL_SCALE_STEPS:,} env steps (`--budget full`) extrapolated"
            if estimate_full_scale
            else "."
        )
        + (" linearly from that speed." if estimate_full_scale else ""),
        "",
        "| env | algorithm | env steps / s |" + (" one full-scale run |" if estimate_full_scale else ""),
        "|---|---|---|" + ("---|" if estimate_full_scale else ""),
    ]
    total_hours = 0.0
    for (env, algo), finals in grouped.items():
        speeds = [r["env_steps"] / r["wall_time_s"] for r in finals if r["wall_time_s"] > 0 and r["env_steps"] > 0]
        if speeds:
            speed = float(np.mean(speeds))
            hours = FULL_SCALE_STEPS / speed / 3600
            total_hours += hours
            estimate = f" {hours:.1f} h |" if estimate_full_scale else ""
            lines.append(f"| {env} | {LABELS.get(algo, algo)} | {speed:,.0f} |{estimate}")
    if estimate_full_scale and total_hours:
        lines += [
            "",
            f"One seed of every run above at full scale: {total_hours:.1f} h of one worker "
            f"(× {len(BUDGETS['full'].seeds)} seeds for the full budget's default, divided by `--workers`).",
        ]
    if unfinished:
        lines += ["", f"Unfinished runs (re-run the same command to continue): {', '.join(unfinished)}."]
    return "\n".join(lines) + "\n"
