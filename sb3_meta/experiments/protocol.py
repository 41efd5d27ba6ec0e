"""The protocol of the paper's Appendix C for one run (one env, one algorithm, one seed), resumable.

A run trains in chunks of whole meta-iterations; after each chunk it evaluates the model on the fixed held-out
tasks (``evaluate_meta_policy``: one VPG inner step for the MAML family, whole 5-episode trials for the RL²
family), checkpoints the model atomically and appends one row to its CSV, in that order. A re-run of the same
command reloads the checkpoint, re-evaluates it if its row was lost, and continues; a finished run is skipped.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import krazy_gym  # noqa: F401  (registers the Krazy World ids, also in worker processes)
import meta_envs  # noqa: F401  (registers the benchmark ids, also in worker processes)
from sb3_meta.common.evaluation import HEURISTIC_KEYS, MetaEvalReport, evaluate_meta_policy, random_agent_returns
from sb3_meta.common.held_out import draw_held_out_tasks
from sb3_meta.common.save_util import MIGRATE_COMMAND, OldFormatError
from sb3_meta.common.type_aliases import EnvSpec
from sb3_meta.experiments.budgets import ALGORITHMS, FAMILIES, Budget
from sb3_meta.experiments.lock import experiment_lock
from sb3_meta.experiments.results import (
    EVALUATION_COLUMNS,
    TASK_COLUMNS,
    ExperimentFileError,
    ExperimentSettingsError,
    Row,
    append_row,
    append_rows,
    atomic_write,
    read_json,
    read_rows,
    write_json,
    write_rows,
)
from sb3_meta.version import __version__

POLICIES = {"maml": "MlpPolicy", "rl2": "MlpLstmPolicy"}
Log = Callable[[str], None]


def run_folder(out: Path, env_name: str, algo: str, seed: int) -> Path:
    return out / "runs" / env_name / algo / f"seed_{seed}"


#: the experiment's test tasks: ``held_out_tasks(env, n_tasks)`` draws them from ``TEST_TASK_SEED``
held_out_tasks = draw_held_out_tasks


def held_out_env(env: EnvSpec, held_out_kwargs: Mapping[str, Any] | None = None) -> EnvSpec:
    """The env whose task stream the held-out test tasks of ``env`` come from: ``env`` itself, or, with
    ``held_out_kwargs`` (a suite's, e.g. Meta-World's ``split="test"``), the registered id ``env`` made with them."""
    if not held_out_kwargs:
        return env
    if not isinstance(env, str):
        raise ValueError(f"held_out_kwargs {dict(held_out_kwargs)} need a registered env id, not {env!r}")
    return functools.partial(gym.make, env, **held_out_kwargs)


def random_agent(env: EnvSpec, tasks: Sequence[Any], episodes_per_task: int, seed: int = 0) -> Row:
    """A uniform-random agent on ``tasks``: mean episode return (and the Krazy World heuristics) over
    ``episodes_per_task`` episodes of each task, averaged over tasks; ``task_returns`` holds the per-task means
    (not a column of ``random_agent.csv``)."""
    per_task, heuristics = random_agent_returns(env, tasks, episodes_per_task, seed=seed)
    return {
        "n_test_tasks": len(tasks),
        "episodes_per_task": episodes_per_task,
        "return_mean": float(per_task.mean()),
        "return_std": float(per_task.std()),
        **{key: float(np.mean(heuristics[key])) if heuristics else np.nan for key in HEURISTIC_KEYS},
        "task_returns": per_task,
    }


def evaluation_row(model: Any, tasks: Sequence[Any], report: MetaEvalReport | None = None) -> Row:
    """The paper's test-time numbers of ``model`` (any of the four algorithms) on ``tasks``, means over tasks.

    ``adapted_return`` is what the learning curves show: the post-update return (MAML family) or the mean
    return of the exploit episodes (RL² family); ``gap`` is it minus the pre-update / explore return. With a
    ``report`` that has its untrained control (``evaluate_meta_policy(..., controls=True)``),
    ``untrained_return`` is the control's ``adapted_return`` and ``meta_learning_gain`` the difference.
    ``success_rate`` (only for envs that report ``info["success"]``) is the mean of ``report.success_rates``.

    :param report: the evaluation to summarise (default: ``evaluate_meta_policy(model, tasks)`` now)
    """
    report = evaluate_meta_policy(model, tasks) if report is None else report
    summary = report.summary()
    row: Row = {key: summary[key] for key in (report.before_key, report.adapted_key, "gap")}
    row["adapted_return"], row["adapted_return_std"] = summary[report.adapted_key], float(report.adapted_returns.std())
    if report.untrained is not None:
        row["untrained_return"] = float(report.untrained.adapted_returns.mean())
        row["meta_learning_gain"] = row["adapted_return"] - row["untrained_return"]
    for key in HEURISTIC_KEYS:
        row[key] = summary.get(key, np.nan)  # the mean over the tasks with statistics
    if "success_rate" in summary:  # an optional column (results.OPTIONAL_COLUMNS): Meta-World's metric
        row["success_rate"] = summary["success_rate"]
    return row


def task_rows(report: MetaEvalReport, policy: str) -> list[Row]:
    """One ``TASK_COLUMNS`` row per task (without the run's columns) of ``report``."""
    return [
        {"policy": policy, "task": index, "before_return": float(before), "adapted_return": float(after)}
        for index, (before, after) in enumerate(zip(report.before_returns, report.adapted_returns, strict=True))
    ]


def _load_checkpoint(cls: type[Any], path: Path, env: EnvSpec, folder: Path) -> Any:
    try:
        return cls.load(path, env=env, device="cpu")
    except OldFormatError as error:
        out = folder.parents[3] if len(folder.parents) > 3 else folder
        raise ExperimentFileError(
            f"{path} is a checkpoint of the old format (pickled entries), which sb3_meta no longer loads by default. "
            f"If this experiment wrote it, convert it once with `{MIGRATE_COMMAND} {path}` (or every checkpoint of "
            f"the experiment: `{MIGRATE_COMMAND} {out}`) and run again"
        ) from error
    except Exception as error:  # zip, pickle, torch and the algorithms' own checks all raise their own types
        raise ExperimentFileError(
            f"{path} cannot be loaded as a {cls.__name__} checkpoint ({error}); delete {folder} to restart that run "
            "from scratch, or pass another --out"
        ) from error


class Run:
    """One (env, algorithm, seed) of an experiment, kept in ``run_folder(out, env_name, algo, seed)``:
    ``run.json`` (settings, finished flag), ``model.zip`` (the last evaluated model), ``evaluations.csv``.

    :param env: a registered env id or a callable making one env of the task-distribution protocol
    :param env_name: the env's name in folders and CSVs (the id for a registered env)
    :param algo: ``maml``, ``emaml``, ``rl2`` or ``erl2``
    :param seed: the run's seed (training envs, networks, sampling)
    :param budget: the experiment's size
    :param out: the experiment folder
    :param overrides: constructor arguments that replace the budget's (``--hyperparams``); recorded in
        ``run.json``, so a run resumes only under the same overrides
    :param held_out_kwargs: keyword arguments that make the env of the held-out test tasks from the id ``env``
        (a suite's :attr:`~sb3_meta.experiments.suites.Suite.held_out_kwargs`, e.g. Meta-World's test split;
        default: the training env); recorded in ``run.json`` when given
    """

    def __init__(
        self,
        env: EnvSpec,
        env_name: str,
        algo: str,
        seed: int,
        budget: Budget,
        out: Path,
        overrides: Mapping[str, Any] | None = None,
        held_out_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        if algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algo!r}: choose among {', '.join(ALGORITHMS)}")
        self.env, self.env_name, self.algo, self.seed, self.budget = env, env_name, algo, seed, budget
        self.held_out_env = held_out_env(env, held_out_kwargs)
        self.out, self.overrides, self.held_out_kwargs = out, dict(overrides or {}), dict(held_out_kwargs or {})
        self.hyperparameters = {**budget.hyperparameters(algo), **self.overrides}
        self.folder = run_folder(out, env_name, algo, seed)
        self.state_path = self.folder / "run.json"
        self.csv_path = self.folder / "evaluations.csv"
        self.checkpoint = self.folder / "model.zip"
        self.tasks_path = self.folder / "task_returns.csv"
        self.schedule = budget.schedule(algo)
        self.config = {"env": env_name, "algo": algo, "seed": seed, **budget.config(algo)}
        self.config["hyperparameters"] = self.hyperparameters
        if held_out_kwargs:  # only then, so that the runs of suites without them keep their run.json
            self.config["held_out_kwargs"] = dict(held_out_kwargs)

    @property
    def label(self) -> str:
        return f"{self.env_name} {self.algo} seed {self.seed}"

    def check_settings(self) -> None:
        """Raise :class:`ExperimentSettingsError` if the algorithm refuses this run's constructor arguments
        (checked without making an env or a network)."""
        try:
            ALGORITHMS[self.algo].check_arguments(POLICIES[FAMILIES[self.algo]], seed=self.seed, **self.hyperparameters)
        except (TypeError, ValueError) as error:
            raise ExperimentSettingsError(
                f"{self.label} (budget {self.budget.name!r}) cannot run: {error}. Change the budget's or suite's "
                "settings, or pass --hyperparams"
            ) from None

    def check(self) -> bool:
        """Check the run's files against this run's settings; True if the run is already finished."""
        state = read_json(self.state_path)
        if state is None:
            if self.csv_path.exists() or self.checkpoint.exists():
                raise ExperimentFileError(
                    f"{self.folder} holds results but no run.json, so they cannot be matched to settings: "
                    "delete that folder to restart the run, or pass another --out"
                )
            return False
        # JSON round trip so that tuples and lists compare alike
        saved, wanted = state.get("config"), _plain(self.config)
        if saved != wanted:
            changed = sorted(key for key in wanted if not isinstance(saved, dict) or saved.get(key) != wanted[key])
            raise ExperimentFileError(
                f"{self.folder} holds a run made with other settings (differing: {', '.join(changed) or 'all'}; "
                f"it was --budget {saved.get('budget') if isinstance(saved, dict) else '?'}): pass another --out, or "
                "delete that folder to restart the run"
            )
        read_rows(self.csv_path, EVALUATION_COLUMNS)
        return bool(state.get("finished"))

    def rows(self) -> list[Row]:
        return read_rows(self.csv_path, EVALUATION_COLUMNS)

    def task_rows(self) -> list[Row]:
        """The per-task rows (``TASK_COLUMNS``) of the run: every evaluation's and the untrained control's."""
        return read_rows(self.tasks_path, TASK_COLUMNS)

    def _evaluate(self, model: Any, tasks: list[Any], index: int) -> Row:
        """Evaluate ``model`` (and, the first time, its untrained control), append the per-task rows."""
        known = [row for row in self.task_rows() if row["policy"] == "untrained"]
        trials = self.budget.eval_trials[FAMILIES[self.algo]]
        report = evaluate_meta_policy(model, tasks, trials_per_task=trials, controls=not known)
        row = evaluation_row(model, tasks, report)
        steps = int(model.num_timesteps)
        run = {"env": self.env_name, "algo": self.algo, "seed": self.seed}
        new = [{**run, "evaluation": index, "env_steps": steps, **task} for task in task_rows(report, "trained")]
        if report.untrained is not None:
            new += [{**run, "evaluation": 0, "env_steps": 0, **t} for t in task_rows(report.untrained, "untrained")]
            control = float(report.untrained.adapted_returns.mean())
        else:
            control = float(np.mean([task["adapted_return"] for task in known]))
        row["untrained_return"], row["meta_learning_gain"] = control, row["adapted_return"] - control
        row["_task_rows"] = new
        return row

    def execute(self, max_evaluations: int | None = None, log: Log = print) -> list[Row]:
        """Run (or continue) until the last evaluation of the schedule, or ``max_evaluations`` new ones.

        The process holds the run folder's own lock meanwhile, so that a worker still running this run (e.g. one
        left behind by a killed command) makes this one refuse instead of both writing the folder."""
        with experiment_lock(self.folder):
            return self._execute(max_evaluations, log)

    def _execute(self, max_evaluations: int | None, log: Log) -> list[Row]:
        if self.check():
            log(f"[{self.label}] finished earlier, skipped")
            return self.rows()
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json(self.state_path, {"config": self.config, "finished": False, "sb3_meta": __version__})
        rows = self.rows()
        model = self._model(rows)
        steps = int(model.num_timesteps)
        if steps not in self.schedule:
            raise ExperimentFileError(
                f"{self.checkpoint} is at {steps} env steps, which this run's schedule never checkpoints: it belongs "
                f"to another experiment; delete {self.folder} to restart the run, or pass another --out"
            )
        kept = [row for row in rows if row["env_steps"] <= steps]
        if len(kept) < len(rows):  # rows past the checkpoint: only a copied-in older checkpoint leaves these
            write_rows(self.csv_path, kept, EVALUATION_COLUMNS)
        rows = kept
        all_task_rows = self.task_rows()  # per-task rows of an evaluation whose row was not written are redone
        kept_tasks = [row for row in all_task_rows if row["policy"] == "untrained" or row["evaluation"] < len(rows)]
        if len(kept_tasks) < len(all_task_rows):
            write_rows(self.tasks_path, kept_tasks, TASK_COLUMNS)
        tasks = held_out_tasks(self.held_out_env, self.budget.n_test_tasks)
        wall = float(rows[-1]["wall_time_s"]) if rows else 0.0
        done = 0
        if not rows or rows[-1]["env_steps"] < steps:  # the checkpoint's own evaluation was not written
            start = time.perf_counter()
            row = self._evaluate(model, tasks, len(rows))
            wall += time.perf_counter() - start
            rows.append(self._record(model, row, len(rows), wall, log))
            done += 1
        elif rows:
            log(f"[{self.label}] resumed at {steps:,} env steps ({len(rows)} evaluations kept)")
        for target in self.schedule:
            if target <= model.num_timesteps:
                continue
            if max_evaluations is not None and done >= max_evaluations:
                return rows
            start = time.perf_counter()
            model.learn(target - model.num_timesteps, reset_num_timesteps=False)
            row = self._evaluate(model, tasks, len(rows))
            wall += time.perf_counter() - start
            rows.append(self._record(model, row, len(rows), wall, log))
            done += 1
        write_json(self.state_path, {"config": self.config, "finished": True, "sb3_meta": __version__})
        return rows

    def _model(self, rows: list[Row]) -> Any:
        cls = ALGORITHMS[self.algo]
        if self.checkpoint.exists():
            model = _load_checkpoint(cls, self.checkpoint, self.env, self.folder)
            if type(model) is not cls or model.seed != self.seed:
                raise ExperimentFileError(
                    f"{self.checkpoint} is a {type(model).__name__} of seed {model.seed}, not {cls.__name__} of seed "
                    f"{self.seed}: delete {self.folder} to restart that run, or pass another --out"
                )
            return model
        if rows:
            raise ExperimentFileError(
                f"{self.csv_path} has {len(rows)} evaluations but {self.checkpoint} is missing, so the run cannot "
                f"continue where they end: delete {self.folder} to restart that run"
            )
        return cls(POLICIES[FAMILIES[self.algo]], self.env, seed=self.seed, **self.hyperparameters)

    def _record(self, model: Any, row: Row, index: int, wall: float, log: Log) -> Row:
        steps = int(model.num_timesteps)
        new_task_rows = row.pop("_task_rows", [])
        row = {
            "env": self.env_name,
            "algo": self.algo,
            "seed": self.seed,
            "evaluation": index,
            "env_steps": steps,
            "meta_updates": steps // self.budget.meta_iteration_steps(self.algo),
            **row,
            "wall_time_s": wall,
        }
        atomic_write(self.checkpoint, model.save, binary=True)  # first the model, then its per-task rows and row
        append_rows(self.tasks_path, new_task_rows, TASK_COLUMNS)
        append_row(self.csv_path, row, EVALUATION_COLUMNS)
        before = row.get("pre_update_return", row.get("explore_return"))
        what = "post-update" if FAMILIES[self.algo] == "maml" else "exploit"
        log(
            f"[{self.label}] {steps:>11,} env steps  {what} return {row['adapted_return']:.3f} "
            f"(before adaptation {before:.3f}, untrained control {row['untrained_return']:.3f})  {wall:6.0f} s"
        )
        return row


def _plain(value: Any) -> Any:
    """``value`` as JSON reads it back (tuples become lists)."""
    import json

    return json.loads(json.dumps(value, default=str))
