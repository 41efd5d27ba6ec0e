"""The files of an experiment folder: per-run evaluation CSVs, run state, the merged CSV; all written safely.

Appends are flushed and fsynced row by row; whole-file writes go to a temporary file first and are moved into
place with ``os.replace``, so an interrupted run leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from sb3_meta.common.save_util import atomic_file

#: one row per evaluation of one run
EVALUATION_COLUMNS = (
    "env",
    "algo",
    "seed",
    "evaluation",
    "env_steps",
    "meta_updates",
    "pre_update_return",
    "post_update_return",
    "explore_return",
    "exploit_return",
    "adapted_return",
    "adapted_return_std",
    "gap",
    "untrained_return",
    "meta_learning_gain",
    "tile_types_visited",
    "death_tile_deaths",
    "goals",
    "wall_time_s",
)
#: one row per env: a uniform-random agent on the same held-out tasks
RANDOM_AGENT_COLUMNS = (
    "env",
    "n_test_tasks",
    "episodes_per_task",
    "return_mean",
    "return_std",
    "tile_types_visited",
    "death_tile_deaths",
    "goals",
)
#: one row per held-out task and evaluation of one run (``policy``: ``trained`` for the run's model at that
#: evaluation, ``untrained`` for its untrained control, evaluated once, at evaluation 0), and per task of the
#: random agent (``policy`` ``random``, ``algo`` and ``seed`` empty): the score matrices of the statistics
TASK_COLUMNS = (
    "env",
    "algo",
    "seed",
    "policy",
    "evaluation",
    "env_steps",
    "task",
    "before_return",
    "adapted_return",
)
#: the closer final evaluation of finished runs (:mod:`sb3_meta.experiments.final_evaluation`)
FINAL_TASK_COLUMNS = (*TASK_COLUMNS, "trials")
FINAL_TASKS_FILE = "final_task_returns.csv"
FINAL_EVALUATIONS_FILE = "final_evaluations.csv"

#: columns that a CSV has, after its own columns, only when one of its rows holds them: ``success_rate``
#: (``evaluation_row`` of an env that reports ``info["success"]``, such as Meta-World); the files of every
#: other env keep exactly their columns above
OPTIONAL_COLUMNS = ("success_rate",)
_TEXT_COLUMNS = {"env", "algo", "policy"}
_INT_COLUMNS = {
    "seed",
    "evaluation",
    "env_steps",
    "meta_updates",
    "n_test_tasks",
    "episodes_per_task",
    "task",
    "trials",
}

Row = dict[str, Any]


class ExperimentFileError(Exception):
    """A result file, checkpoint or run state that cannot be used; the message says what to do."""


class ExperimentSettingsError(ExperimentFileError):
    """A run's settings (budget, suite and ``--hyperparams`` together) that its algorithm refuses, found before
    any run starts; the message names the run and the fix."""


def atomic_write(path: Path, write: Callable[[Any], None], binary: bool = False) -> None:
    """Write ``path`` through ``write(file)`` into a temporary file of the same folder, then ``os.replace``
    (:func:`~sb3_meta.common.save_util.atomic_file`: fsynced, removed on failure, and the temporaries of
    killed writers are deleted on the next write)."""
    with atomic_file(path, binary=binary) as file:
        write(file)


def _format(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _parse(column: str, text: str) -> Any:
    if column in _TEXT_COLUMNS:
        return text
    if text == "":
        return math.nan
    return int(text) if column in _INT_COLUMNS else float(text)


def _with_optional_columns(columns: Sequence[str], rows: Sequence[Row]) -> tuple[str, ...]:
    extra = [c for c in OPTIONAL_COLUMNS if c not in columns and any(row.get(c) is not None for row in rows)]
    return (*columns, *extra)


def _header(path: Path) -> list[str] | None:
    with path.open(newline="") as file:
        return next(csv.reader(file), None)


def _file_columns(header: Sequence[str], columns: Sequence[str]) -> bool:
    """Whether a file with ``header`` holds ``columns`` (and optional columns after them)."""
    n = len(columns)
    return tuple(header[:n]) == tuple(columns) and all(c in OPTIONAL_COLUMNS for c in header[n:])


def write_rows(path: Path, rows: Iterable[Row], columns: Sequence[str]) -> None:
    """(Re)write a whole CSV atomically (with the :data:`OPTIONAL_COLUMNS` that its rows hold)."""
    rows = list(rows)
    columns = _with_optional_columns(columns, rows)

    def write(file: Any) -> None:
        writer = csv.writer(file)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_format(row.get(column)) for column in columns])

    atomic_write(path, write)


def append_row(path: Path, row: Row, columns: Sequence[str]) -> None:
    """Append one row (and the header to a new file), flushed to disk before returning."""
    append_rows(path, [row], columns)


def append_rows(path: Path, rows: Iterable[Row], columns: Sequence[str]) -> None:
    """Append rows (and the header to a new file, with the :data:`OPTIONAL_COLUMNS` that the rows hold), flushed
    to disk before returning; rows appended to an existing file get its columns."""
    rows = list(rows)
    new = not path.exists() or path.stat().st_size == 0
    header = None if new else _header(path)
    columns = tuple(header) if header and _file_columns(header, columns) else _with_optional_columns(columns, rows)
    with path.open("a", newline="") as file:
        writer = csv.writer(file)
        if new:
            writer.writerow(columns)
        for row in rows:
            writer.writerow([_format(row.get(column)) for column in columns])
        file.flush()
        os.fsync(file.fileno())


def read_rows(path: Path, columns: Sequence[str]) -> list[Row]:
    """The rows of a CSV written by this module; a foreign or damaged file raises :class:`ExperimentFileError`."""
    if not path.exists():
        return []
    fix = "move it away or delete it (and its run folder) to start over, or pass another --out"
    try:
        with path.open(newline="") as file:
            reader = csv.reader(file)
            header = next(reader, None)
            if header is None:
                return []
            if not _file_columns(header, columns):
                raise ExperimentFileError(
                    f"{path} is not a results file of this version (its columns are {header[:4]}...): {fix}"
                )
            columns = header
            rows = []
            for number, values in enumerate(reader, start=2):
                if len(values) != len(columns):
                    raise ExperimentFileError(f"{path}, line {number}: {len(values)} fields, not {len(columns)}: {fix}")
                rows.append({column: _parse(column, value) for column, value in zip(columns, values, strict=True)})
            return rows
    except (UnicodeDecodeError, csv.Error) as error:
        raise ExperimentFileError(f"{path} cannot be read as CSV ({error}): {fix}") from error
    except ValueError as error:
        raise ExperimentFileError(f"{path} holds a value that is not a number ({error}): {fix}") from error


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object written by :func:`write_json`, ``None`` if absent; damaged: :class:`ExperimentFileError`."""
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ExperimentFileError(f"{path} is damaged ({error}): delete its run folder to restart that run") from error
    if not isinstance(data, dict):
        raise ExperimentFileError(f"{path} is not a run state file: delete its run folder to restart that run")
    return data


def write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write(path, lambda file: json.dump(data, file, indent=2, sort_keys=True, default=str))
