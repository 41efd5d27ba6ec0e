"""The benchmarks command: suites and budgets, the tiny navigation budget end to end, resuming, bad input."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import pytest

from sb3_meta import EMAML
from sb3_meta.experiments import Run
from sb3_meta.experiments.benchmarks import SUITES, main
from sb3_meta.experiments.results import EVALUATION_COLUMNS, read_rows

NAVIGATION = SUITES["navigation"]


def test_the_full_navigation_budget_is_the_published_one() -> None:
    # pytorch-maml-rl configs/maml/2d-navigation.yaml: 500 batches of 20 tasks x 20 trajectories x 100 steps,
    # sampled before and after the inner step.
    full = NAVIGATION.budgets["full"]
    assert full.n_train_tasks == 20 and full.maml["pre_update_episodes"] == 20 and full.maml["inner_lr"] == 0.1
    assert full.meta_iteration_steps("maml") == 20 * 20 * 100 * 2
    assert full.schedule("maml")[-1] == 500 * full.meta_iteration_steps("maml") and len(full.seeds) >= 3


def test_tiny_navigation_budget_runs_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tiny = NAVIGATION.budgets["tiny"]
    main(["--suite", "navigation", "--budget", "tiny", "--out", str(tmp_path), "--max-evaluations", "1"])
    for algo in NAVIGATION.algos:  # stopped after one evaluation (the one before training)
        assert [r["env_steps"] for r in Run("Navigation2D-v0", "Navigation2D-v0", algo, 0, tiny, tmp_path).rows()] == [
            0
        ]
    main(["--suite", "navigation", "--budget", "tiny", "--out", str(tmp_path), "--report-only"])
    partial = read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS)  # the reports of unfinished runs
    assert sorted((row["algo"], row["env_steps"]) for row in partial) == [("emaml", 0), ("maml", 0)]
    assert "Unfinished runs" in (tmp_path / "summary.md").read_text()
    main(["--suite", "navigation", "--budget", "tiny", "--out", str(tmp_path)])
    rows = read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS)
    for algo in NAVIGATION.algos:
        mine = [row for row in rows if row["algo"] == algo]
        assert [row["env_steps"] for row in mine] == tiny.schedule("maml")  # resumed, no duplicate rows
        for row in mine:
            # -distance per step, 100 steps: within [-100 * (farthest goal + farthest reach), 0]
            assert -100 * (0.75 + 10.0) < row["post_update_return"] < 0
            assert math.isfinite(row["untrained_return"])
    assert (tmp_path / "learning_curves.png").exists() and (tmp_path / "summary.md").exists()
    capsys.readouterr()
    main(["--suite", "navigation", "--budget", "tiny", "--out", str(tmp_path)])
    assert "2 runs, 2 already finished" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--suite", "navigation", "--budget", "tiny", "--envs", "KrazyWorld-v0"], "not in suite navigation"),
        (["--suite", "nope", "--budget", "tiny"], "invalid choice"),
        (["--suite", "navigation", "--budget", "tiny", "--hyperparams", "n_tasks:3"], "schedule"),
    ],
)
def test_bad_arguments_are_refused_with_a_message(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as error:
        main([*argv, "--out", str(tmp_path)])
    assert error.value.code == 2 and message in capsys.readouterr().err


def test_report_only_needs_an_earlier_experiment(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as error:
        main(["--suite", "navigation", "--budget", "tiny", "--report-only", "--out", str(tmp_path / "none")])
    assert error.value.code == 2 and "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


@pytest.mark.parametrize("algo", ["maml", "emaml"])
def test_the_zoo_section_of_navigation_is_the_full_budget(algo: str) -> None:
    yaml = pytest.importorskip("yaml")
    import torch as th

    from sb3_meta.zoo.algorithms import ZOO_KEYS, unknown_keys
    from sb3_meta.zoo.launcher import default_config

    section = yaml.safe_load(default_config(algo).read_text())["Navigation2D-v0"]
    assert unknown_keys(algo, section) == set()
    full = NAVIGATION.budgets["full"]
    assert section["n_timesteps"] == full.timesteps["maml"]
    arguments = {key: value for key, value in section.items() if key not in ZOO_KEYS}
    arguments["policy_kwargs"] = eval(arguments["policy_kwargs"], {"dict": dict, "nn": th.nn})
    expected = full.hyperparameters(algo)
    if algo == "emaml":  # the benchmark runs E-MAML at its default weight
        expected["exploration_weight"] = inspect.signature(EMAML).parameters["exploration_weight"].default
    assert {key: arguments[key] for key in expected} == expected


def test_every_suite_runs_through_the_command(tmp_path: Path) -> None:
    """The locomotion suite (the quickest of the physics suites) through ``main``, as a user runs it."""
    pytest.importorskip("mujoco")
    argv = ["--suite", "locomotion", "--budget", "tiny", "--out", str(tmp_path), "--algos", "maml"]
    result = main([*argv, "--envs", "HalfCheetahVel-v0"])
    tiny = SUITES["locomotion"].budgets["tiny"]
    rows = read_rows(tmp_path / "evaluations.csv", EVALUATION_COLUMNS)
    assert [row["env_steps"] for row in rows] == tiny.schedule("maml") and result is not None
    assert {"navigation", "locomotion", "metaworld-ml1"} <= set(SUITES)


def test_held_out_kwargs_are_recorded_used_and_checked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A suite's held-out env (Meta-World: ``split="test"``) is in ``run.json``; a resume under other held-out
    settings is refused, and the final evaluation draws its tasks from the same env as the run's evaluations."""
    from sb3_meta.experiments import final_evaluation
    from sb3_meta.experiments.results import ExperimentFileError

    tiny = NAVIGATION.budgets["tiny"]
    kwargs = {"max_episode_steps": 100}  # a gym.make keyword that leaves Navigation2D-v0's tasks as they are
    run = Run("Navigation2D-v0", "Navigation2D-v0", "maml", 0, tiny, tmp_path, held_out_kwargs=kwargs)
    assert run.held_out_env().spec.max_episode_steps == 100
    run.execute(log=lambda _: None)
    assert run.config["held_out_kwargs"] == kwargs and run.check()
    with pytest.raises(ExperimentFileError, match="held_out_kwargs"):
        Run("Navigation2D-v0", "Navigation2D-v0", "maml", 0, tiny, tmp_path).check()
    drawn = []
    real = final_evaluation.held_out_tasks

    def recording(env, *args):
        drawn.append(env)
        return real(env, *args)

    monkeypatch.setattr(final_evaluation, "held_out_tasks", recording)
    final_evaluation.evaluate_finished_runs(tmp_path, trials=1, log=lambda _: None)
    assert len(drawn) == 1 and drawn[0].keywords == kwargs and drawn[0].args == ("Navigation2D-v0",)


def test_a_suite_whose_package_is_missing_names_its_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_meta.experiments import suites

    monkeypatch.setattr(suites.importlib.util, "find_spec", lambda name: None)
    assert SUITES["locomotion"].missing_extra() == 'pip install "sb3-meta[mujoco]"'
    assert SUITES["navigation"].missing_extra() is None


def _every_budget() -> list[tuple[str, object, str]]:
    from sb3_meta.experiments.budgets import BUDGETS, PAPER_ALGORITHMS

    cases = [(f"paper/{name}", budget, algo) for name, budget in BUDGETS.items() for algo in PAPER_ALGORITHMS]
    for suite_name, suite in SUITES.items():
        algos = sorted({*suite.algos, "promp"})  # ProMP runs on every suite when named with --algos
        cases += [(f"{suite_name}/{name}", budget, algo) for name, budget in suite.budgets.items() for algo in algos]
    return cases


@pytest.mark.parametrize("where, budget, algo", _every_budget(), ids=lambda value: str(getattr(value, "name", value)))
def test_every_budget_gives_every_algorithm_settings_it_accepts(where: str, budget: object, algo: str) -> None:
    """The small and full budgets are never run by the tests, so their settings are checked here: E-MAML once got
    ProMP's ``meta_steps=5`` in the locomotion and Meta-World suites and refused it when its first run started."""
    run = Run("KrazyWorld-v0", "KrazyWorld-v0", algo, 0, budget, Path("unused"))  # type: ignore[arg-type]
    run.check_settings()


def test_settings_an_algorithm_refuses_stop_the_command_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    argv = ["--suite", "navigation", "--budget", "tiny", "--out", str(out), "--hyperparams", "meta_steps:3"]
    with pytest.raises(SystemExit) as error:
        main(argv)
    message = capsys.readouterr().err
    assert error.value.code == 2
    assert "Navigation2D-v0 emaml seed 0" in message and "set meta_steps=1" in message
    assert not (out / "runs").exists()  # MAML, listed first, did not start either
