"""The paper command: the tiny budget writes every file; runs resume after interruption; bad files are refused."""

from __future__ import annotations

import dataclasses
import inspect
import math
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from sb3_meta import EMAML, MAML, RL2
from sb3_meta.experiments import BUDGETS, ExperimentFileError, Run, run_experiment
from sb3_meta.experiments.paper import main
from sb3_meta.experiments.results import (
    EVALUATION_COLUMNS,
    RANDOM_AGENT_COLUMNS,
    TASK_COLUMNS,
    atomic_write,
    read_rows,
)

TINY = BUDGETS["tiny"]
# Four evaluations per run (0 and after each of three meta-iterations), to interrupt one in the middle.
LONGER = dataclasses.replace(
    TINY,
    maml={**TINY.maml, "n_steps_per_task": 48},  # meta-iterations of 192 env steps
    timesteps={"maml": 576, "rl2": 192},
    eval_interval={"maml": 192, "rl2": 64},
)
ENV = {"KrazyWorld-v0": "KrazyWorld-v0"}


def header(path: Path) -> list[str]:
    return path.read_text().splitlines()[0].split(",")


def steps_of(out: Path, algo: str) -> list[int]:
    return [row["env_steps"] for row in Run("KrazyWorld-v0", "KrazyWorld-v0", algo, 0, LONGER, out).rows()]


def test_tiny_budget_writes_every_csv_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = main(["--budget", "tiny", "--out", str(tmp_path)])
    assert header(tmp_path / "evaluations.csv") == list(EVALUATION_COLUMNS)
    assert header(tmp_path / "random_agent.csv") == list(RANDOM_AGENT_COLUMNS)
    rows = read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS)
    runs = {(row["env"], row["algo"], row["seed"]) for row in rows}
    assert runs == {
        (env, algo, 0) for env in ("KrazyWorld-v0", "KrazyMaze-v0") for algo in ("maml", "emaml", "rl2", "erl2")
    }
    for row in rows:
        maml = row["algo"] in ("maml", "emaml")
        before, after = ("pre_update_return", "post_update_return") if maml else ("explore_return", "exploit_return")
        unused = ("explore_return", "exploit_return") if maml else ("pre_update_return", "post_update_return")
        assert row["adapted_return"] == row[after]
        assert row["gap"] == pytest.approx(row[after] - row[before], abs=1e-5)
        assert all(math.isnan(row[column]) for column in unused)
        krazy_world = row["env"] == "KrazyWorld-v0"
        assert all(
            math.isfinite(row[key]) == krazy_world for key in ("tile_types_visited", "death_tile_deaths", "goals")
        )
        assert row["wall_time_s"] > 0 or row["evaluation"] == 0
        assert math.isfinite(row["untrained_return"])
        assert row["meta_learning_gain"] == pytest.approx(row["adapted_return"] - row["untrained_return"], abs=1e-5)
    schedules = {algo: TINY.schedule(algo) for algo in ("maml", "rl2")}
    for env, algo, seed in runs:
        run_rows = [row for row in rows if (row["env"], row["algo"], row["seed"]) == (env, algo, seed)]
        assert [row["env_steps"] for row in run_rows] == schedules["maml" if "maml" in algo else "rl2"]
        assert [row["evaluation"] for row in run_rows] == list(range(len(run_rows)))
    random = {row["env"]: row for row in read_rows(tmp_path / "random_agent.csv", RANDOM_AGENT_COLUMNS)}
    assert set(random) == {"KrazyWorld-v0", "KrazyMaze-v0"} and random["KrazyMaze-v0"]["return_mean"] < 0
    names = {path.name for path in result.figures}
    assert names == {"learning_curves.png", "gap.png", "heuristics_KrazyWorld-v0.png"}
    for path in result.figures:
        height, width, _ = matplotlib.image.imread(path).shape
        assert height > 200 and width > 200
    summary = (tmp_path / "summary.md").read_text()
    assert "| KrazyWorld-v0 | E-RL² | 1 |" in summary and "| KrazyMaze-v0 | random agent |" in summary
    assert "## Meta-learning gain over the untrained control" in summary
    assert "| KrazyWorld-v0 | E-RL² | RL² |" in summary  # a comparison with IQM and P(A > B)
    task_rows = read_rows(tmp_path / "task_returns.csv", TASK_COLUMNS)
    for env, algo, seed in runs:
        run_rows = [row for row in rows if (row["env"], row["algo"], row["seed"]) == (env, algo, seed)]
        per_task = [row for row in task_rows if (row["env"], row["algo"], row["seed"]) == (env, algo, seed)]
        control = [row["adapted_return"] for row in per_task if row["policy"] == "untrained"]
        assert len(control) == TINY.n_test_tasks  # the control, once per run
        control_mean = sum(control) / len(control)
        assert all(row["untrained_return"] == pytest.approx(control_mean, abs=1e-5) for row in run_rows)
        for row in run_rows:  # every evaluation's per-task scores average to its row
            scores = [
                t["adapted_return"]
                for t in per_task
                if t["policy"] == "trained" and t["evaluation"] == row["evaluation"]
            ]
            assert len(scores) == TINY.n_test_tasks
            assert row["adapted_return"] == pytest.approx(sum(scores) / len(scores), abs=1e-5)
    random_tasks = read_rows(tmp_path / "random_agent_tasks.csv", TASK_COLUMNS)
    assert len(random_tasks) == 2 * TINY.n_test_tasks and {row["policy"] for row in random_tasks} == {"random"}
    # the smoke run exercises E-MAML's exploration term: E-MAML ends with other weights than MAML
    for env in ("KrazyWorld-v0", "KrazyMaze-v0"):
        maml, emaml = (
            algo.load(Run(env, env, name, 0, TINY, tmp_path).checkpoint).policy.parameters_to_vector()
            for name, algo in (("maml", MAML), ("emaml", EMAML))
        )
        assert not np.array_equal(maml, emaml), env
    # the same command again skips every finished run and rewrites the same rows
    capsys.readouterr()
    main(["--budget", "tiny", "--out", str(tmp_path)])
    assert "8 runs, 8 already finished" in capsys.readouterr().out
    assert read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS) == rows
    # --report-only rewrites the same reports from the files, also while another process holds the folder
    from sb3_meta.experiments.lock import experiment_lock

    (tmp_path / "evaluations.csv").unlink()
    with experiment_lock(tmp_path):
        report = main(["--budget", "tiny", "--out", str(tmp_path), "--report-only"])
    assert report.rows == rows == read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS)


def test_interrupted_run_resumes_without_duplicates(tmp_path: Path) -> None:
    algos = ["emaml", "erl2"]
    run_experiment(LONGER, tmp_path, ENV, algos, max_evaluations=2, log=lambda _: None)
    assert steps_of(tmp_path, "emaml") == [0, 192] and steps_of(tmp_path, "erl2") == [0, 64]
    first = Run("KrazyWorld-v0", "KrazyWorld-v0", "emaml", 0, LONGER, tmp_path).rows()
    messages: list[str] = []
    result = run_experiment(LONGER, tmp_path, ENV, algos, log=messages.append)
    assert any("resumed at 192 env steps (2 evaluations kept)" in message for message in messages)
    assert steps_of(tmp_path, "emaml") == [0, 192, 384, 576] and steps_of(tmp_path, "erl2") == [0, 64, 128, 192]
    emaml = Run("KrazyWorld-v0", "KrazyWorld-v0", "emaml", 0, LONGER, tmp_path).rows()
    assert emaml[:2] == first  # earlier rows are kept as they were
    assert [row["evaluation"] for row in emaml] == [0, 1, 2, 3]
    assert [row["meta_updates"] for row in emaml] == [0, 1, 2, 3]
    assert all(a["wall_time_s"] < b["wall_time_s"] for a, b in zip(emaml, emaml[1:], strict=False))
    assert len(result.rows) == 8 and not result.unfinished


def test_lost_row_after_checkpoint_is_evaluated_again(tmp_path: Path) -> None:
    run_experiment(LONGER, tmp_path, ENV, ["maml"], max_evaluations=2, log=lambda _: None)
    run = Run("KrazyWorld-v0", "KrazyWorld-v0", "maml", 0, LONGER, tmp_path)
    lines = run.csv_path.read_text().splitlines(keepends=True)
    run.csv_path.write_text("".join(lines[:-1]))  # killed after the checkpoint at 192 steps, before its row
    messages: list[str] = []
    run_experiment(LONGER, tmp_path, ENV, ["maml"], max_evaluations=1, log=messages.append)
    assert steps_of(tmp_path, "maml") == [0, 192]  # the checkpoint's evaluation, then no training yet
    assert any(message.startswith("[KrazyWorld-v0 maml seed 0]         192 env steps") for message in messages)
    run_experiment(LONGER, tmp_path, ENV, ["maml"], log=lambda _: None)
    assert steps_of(tmp_path, "maml") == [0, 192, 384, 576]
    evaluations = [(row["policy"], row["evaluation"]) for row in run.task_rows()]
    assert sorted(set(evaluations)) == [("trained", i) for i in range(4)] + [("untrained", 0)]
    assert all(evaluations.count(key) == LONGER.n_test_tasks for key in set(evaluations))  # no duplicates


def test_damaged_or_foreign_files_give_a_clear_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--budget", "tiny", "--out", str(tmp_path), "--algos", "maml", "--envs", "KrazyWorld-v0"]
    run_experiment(LONGER, tmp_path, ENV, ["maml"], max_evaluations=1, log=lambda _: None)
    with pytest.raises(SystemExit) as stop:  # same folder, another budget
        main(argv)
    assert stop.value.code == 2 and "made with other settings" in capsys.readouterr().err

    run = Run("KrazyWorld-v0", "KrazyWorld-v0", "maml", 0, LONGER, tmp_path)
    run.checkpoint.write_bytes(b"not a zip file")
    with pytest.raises(ExperimentFileError, match="cannot be loaded as a MAML checkpoint"):
        run_experiment(LONGER, tmp_path, ENV, ["maml"], log=lambda _: None)

    run.csv_path.write_text("step,reward\n1,2\n")
    with pytest.raises(ExperimentFileError, match="not a results file of this version"):
        run_experiment(LONGER, tmp_path, ENV, ["maml"], log=lambda _: None)

    (tmp_path / "random_agent.csv").write_text("\x00\x01garbage")
    run.state_path.write_text("{not json")
    with pytest.raises(ExperimentFileError, match="run.json is damaged"):
        run_experiment(LONGER, tmp_path, ENV, ["maml"], log=lambda _: None)


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path: Path) -> None:
    path = tmp_path / "model.zip"
    path.write_text("old")

    def interrupted(file: object) -> None:
        file.write("half")  # type: ignore[attr-defined]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, interrupted)
    assert path.read_text() == "old" and list(tmp_path.iterdir()) == [path]


def test_hyperparams_override_reaches_the_model_and_binds_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--budget", "tiny", "--out", str(tmp_path), "--algos", "emaml", "--envs", "KrazyWorld-v0"]
    run_experiment(TINY, tmp_path, ENV, ["emaml"], overrides={"exploration_weight": 0.7}, log=lambda _: None)
    run = Run("KrazyWorld-v0", "KrazyWorld-v0", "emaml", 0, TINY, tmp_path, {"exploration_weight": 0.7})
    assert run.check()  # finished, and its run.json holds the override
    model = run._model(run.rows())
    assert model.exploration_weight == 0.7
    with pytest.raises(SystemExit) as stop:  # the same folder without the override is another experiment
        main(argv)
    assert stop.value.code == 2 and "differing: hyperparameters" in capsys.readouterr().err
    for bad, message in [
        (["n_tasks:4"], "sets its schedule"),
        (["exploration_weight"], "write KEY:VALUE"),
        (["no_such_argument:1"], "not an argument of EMAML"),
    ]:
        with pytest.raises(SystemExit):
            main([*argv, "--hyperparams", *bad])
        assert message in capsys.readouterr().err


def test_a_schedule_argument_may_only_reshape_a_meta_iteration() -> None:
    from sb3_meta.experiments.paper import parse_overrides

    full = BUDGETS["full"]  # RL²: 64 envs x 128 steps
    assert parse_overrides(["n_envs:256", "n_steps:32"], ["rl2", "erl2"], full) == {"n_envs": 256, "n_steps": 32}
    with pytest.raises(ValueError, match="16,384 env steps per meta-iteration of rl2 instead of the budget's 8,192"):
        parse_overrides(["n_envs:128"], ["rl2"], full)
    with pytest.raises(ValueError, match="sets the budget's schedule"):  # no budget to compare with
        parse_overrides(["n_envs:256", "n_steps:32"], ["rl2"])
    with pytest.raises(ValueError, match="of maml instead"):  # the MAML family's meta-iteration is not RL²'s
        parse_overrides(["n_steps_per_task:250"], ["maml"], full)


def test_merged_files_cover_every_run_of_the_folder(tmp_path: Path) -> None:
    run_experiment(TINY, tmp_path, ENV, ["maml"], seeds=[0, 1], log=lambda _: None)
    (tmp_path / "runs" / "KrazyWorld-v0" / "maml" / "seed_7").mkdir()  # a folder without run.json is no run
    result = run_experiment(TINY, tmp_path, ENV, ["emaml"], seeds=[0], log=lambda _: None)  # names other runs
    assert {(row["algo"], row["seed"]) for row in result.rows} == {("maml", 0), ("maml", 1), ("emaml", 0)}
    merged = read_rows(result.csv, EVALUATION_COLUMNS)
    assert len(merged) == len(result.rows) and not result.unfinished
    messages: list[str] = []  # a run of other settings in the folder is left out, with a message
    run_experiment(LONGER, tmp_path / "other", ENV, ["maml"], max_evaluations=1, log=lambda _: None)
    (tmp_path / "other" / "runs" / "KrazyWorld-v0" / "maml" / "seed_0").rename(
        tmp_path / "runs" / "KrazyWorld-v0" / "maml" / "seed_5"
    )
    result = run_experiment(TINY, tmp_path, ENV, ["emaml"], seeds=[0], log=messages.append)
    assert ("maml", 5) not in {(row["algo"], row["seed"]) for row in result.rows}
    assert any("maml seed 5] made with other settings" in message for message in messages)


def test_final_evaluation_scores_every_finished_run_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_meta.experiments import final_evaluation
    from sb3_meta.experiments.results import FINAL_TASK_COLUMNS
    from sb3_meta.experiments.statistics import paired_gain

    run_experiment(TINY, tmp_path, ENV, ["maml", "erl2"], log=lambda _: None)
    run_experiment(LONGER, tmp_path / "x", ENV, ["emaml"], max_evaluations=1, log=lambda _: None)  # unfinished
    rows = final_evaluation.main(["--out", str(tmp_path), "--trials", "2"])
    runs = {(row["algo"], row["seed"], row["policy"]) for row in rows}
    assert runs == {(algo, 0, policy) for algo in ("maml", "erl2") for policy in ("trained", "untrained")}
    assert len(rows) == 4 * TINY.n_test_tasks and {row["trials"] for row in rows} == {2}
    summary = read_rows(tmp_path / "final_evaluations.csv", EVALUATION_COLUMNS)
    for row in summary:  # each run's row is the mean over its held-out tasks
        mine = [r["adapted_return"] for r in rows if r["algo"] == row["algo"] and r["policy"] == "trained"]
        assert row["adapted_return"] == pytest.approx(sum(mine) / len(mine), abs=1e-5)
    assert read_rows(tmp_path / "final_task_returns.csv", FINAL_TASK_COLUMNS) == rows
    table = (tmp_path / "final_summary.md").read_text()
    for algo, label in (("maml", "MAML"), ("erl2", "E-RL²")):
        trained, control = (
            np.array([[r["adapted_return"] for r in rows if r["algo"] == algo and r["policy"] == policy]])
            for policy in ("trained", "untrained")
        )
        line = next(line for line in table.splitlines() if f"| {label} | 1 |" in line)
        assert f"| {trained.mean():.3f} | {control.mean():.3f} | {paired_gain(trained, control)} |" in line
    assert final_evaluation.main(["--out", str(tmp_path), "--trials", "2"]) == rows  # nothing evaluated twice
    assert len(read_rows(tmp_path / "final_evaluations.csv", EVALUATION_COLUMNS)) == 2
    with pytest.raises(SystemExit) as stop:
        final_evaluation.main(["--out", str(tmp_path), "--trials", "3"])
    assert stop.value.code == 2 and "--trials 2 to continue" in capsys.readouterr().out


def test_paper_budgets_use_the_values_their_comments_name() -> None:
    # budgets.py's comments name the values each family's paper budgets set and those left at the defaults
    for name in ("small", "full"):
        budget = BUDGETS[name]
        maml = {**inspect_defaults(MAML), **budget.hyperparameters("maml")}
        assert {key: maml[key] for key in ("learning_rate", "ent_coef", "max_grad_norm", "inner_lr")} == {
            "learning_rate": 1e-3,
            "ent_coef": 1e-3,
            "max_grad_norm": 1.0,
            "inner_lr": 0.5,
        }
        assert (maml["pre_update_episodes"], maml["n_steps_per_task"], maml["n_tasks"]) == (8, 128, 32)
        assert (maml["inner_steps"], maml["inner_algo"], maml["meta_algo"], maml["meta_steps"]) == (1, "vpg", "ppo", 1)
        assert (maml["clip_range"], maml["gae_lambda"], maml["gamma"], maml["baseline"]) == (0.2, 0.997, 0.99, "linear")
        assert budget.meta_iteration_steps("maml") == 8192
        rl2 = {**inspect_defaults(RL2), **budget.hyperparameters("rl2")}
        assert (rl2["learning_rate"], rl2["ent_coef"], rl2["gamma"], rl2["gae_lambda"], rl2["max_grad_norm"]) == (
            1e-3,
            1e-3,
            0.99,
            0.997,
            1.0,
        )
        assert (rl2["n_epochs"], rl2["batch_size"], rl2["n_envs"], rl2["n_steps"]) == (2, 2048, 64, 128)
        assert (rl2["clip_range"], rl2["vf_coef"]) == (0.2, 0.5)
        assert rl2["policy_kwargs"]["lstm_hidden_size"] == 64 and rl2["policy_kwargs"]["shared_lstm"]
        assert budget.meta_iteration_steps("rl2") == 8192


def inspect_defaults(algo: type) -> dict[str, object]:
    return {
        name: parameter.default
        for name, parameter in inspect.signature(algo).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }
