"""The paper's experiments: the protocol of Appendix C, budgets, result files and figures.

``python -m sb3_meta.experiments.paper --budget {tiny,small,full} --out DIR`` runs them; see README.md here.
"""

from sb3_meta.experiments.budgets import ALGORITHMS, BUDGETS, PAPER_ENVS, TEST_TASK_SEED, Budget
from sb3_meta.experiments.experiment import ExperimentResult, experiment_runs, report_experiment, run_experiment
from sb3_meta.experiments.protocol import Run, evaluation_row, held_out_tasks, random_agent
from sb3_meta.experiments.results import ExperimentFileError, ExperimentSettingsError

__all__ = [
    "ALGORITHMS",
    "BUDGETS",
    "PAPER_ENVS",
    "TEST_TASK_SEED",
    "Budget",
    "ExperimentFileError",
    "ExperimentResult",
    "ExperimentSettingsError",
    "Run",
    "evaluation_row",
    "experiment_runs",
    "held_out_tasks",
    "random_agent",
    "report_experiment",
    "run_experiment",
]
