"""The benchmark suites of ``python -m sb3_meta.experiments.benchmarks``: which task distributions each suite
runs, from which env the held-out tasks come, and the budgets (sizes and hyperparameters) per algorithm family.

Every suite runs the protocol of the paper command (:mod:`sb3_meta.experiments.protocol`: resumable runs, an
evaluation on fixed held-out tasks after whole meta-iterations, the same CSVs and figures) with its own
:class:`~sb3_meta.experiments.budgets.Budget` objects. Add a suite by adding one entry to :data:`SUITES`.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from typing import Any

import torch as th

import meta_envs  # noqa: F401  (registers the suites' ids)
from sb3_meta.experiments.budgets import Budget
from sb3_meta.experiments.protocol import EnvSpec, held_out_env


@dataclass(frozen=True)
class Suite:
    """A set of task distributions run together, with its budgets.

    :param envs: the registered env ids
    :param budgets: ``tiny`` (the tests' size), ``small`` (fits a 2-core machine), ``full``
    :param algos: the algorithms run by default
    :param source: where the task definitions and the reference settings come from
    :param extra: the ``sb3-meta`` extra the envs need (``pip install "sb3-meta[<extra>]"``), or None
    :param held_out_kwargs: keyword arguments of the env the held-out test tasks (and the random agent's) are
        drawn from, on top of the training env's (Meta-World: ``split="test"``, the benchmark's test goals or
        families); empty: the training env, with the test-task seed
    """

    envs: tuple[str, ...]
    budgets: dict[str, Budget]
    algos: tuple[str, ...]
    source: str
    extra: str | None = None
    held_out_kwargs: dict[str, Any] = field(default_factory=dict)

    def held_out_envs(self) -> dict[str, EnvSpec]:
        """Env id -> the env whose task stream the held-out test tasks of that id are drawn from."""
        return {env_id: held_out_env(env_id, self.held_out_kwargs) for env_id in self.envs}

    def missing_extra(self) -> str | None:
        """The install command of the suite's extra if its package is missing, else None."""
        if self.extra is None or importlib.util.find_spec(self.extra) is not None:
            return None
        return f'pip install "sb3-meta[{self.extra}]"'


# Navigation2D: MAML's point task (Finn et al. 2017, Section 5.3 and Appendix A.2) with pytorch-maml-rl's
# configs/maml/2d-navigation.yaml: 20 tasks a meta-iteration (meta-batch-size), 20 trajectories of 100 steps per
# task before and after the inner step (fast-batch-size), one VPG inner step of α = 0.1 (fast-lr), a 64-64 tanh
# policy, γ = 0.99, GAE λ = 1 with a linear baseline, second order, 500 meta-iterations (num-batches):
# 20 x 20 x 100 x 2 = 80,000 env steps a meta-iteration, 40 M a run. The reference's outer step is TRPO (max KL
# 0.01); here it is the library's PPO meta-update with Adam (β = 1e-2, one epoch: see README.md, "Benchmarks").
_NAVIGATION_MAML: dict[str, Any] = {
    "n_steps_per_task": 2000,
    "pre_update_episodes": 20,
    "inner_lr": 0.1,
    "gamma": 0.99,
    "gae_lambda": 1.0,
    "learning_rate": 1e-2,
    "meta_steps": 1,
    "ent_coef": 0.0,
    "policy_kwargs": {"net_arch": [64, 64], "activation_fn": th.nn.Tanh},
}
_NAVIGATION_RL2: dict[str, Any] = {"episodes_per_trial": 2, "explore_episodes": 1, "n_steps": 200}


# Locomotion (MAML's HalfCheetah tasks, horizon 200). MAML family: ProMP's MAML settings
# (run_scripts/maml_run_mujoco.py of jonasrothfuss/ProMP): 40 tasks per meta-iteration, 20 episodes per task
# (4,000 steps), inner step size 0.1, γ 0.99, GAE λ 1, normalised advantages, a linear feature baseline, a
# (64, 64) Gaussian MLP; their meta-optimiser (TRPO) replaced by this library's PPO meta-update (5 steps, the
# paper's 1e-3). One meta-iteration: 40 x 4,000 x 2 = 320,000 env steps. RL² family (ours): trials of 2
# episodes (1 explore, 1 exploit), 40 in parallel, 400-step rollouts (one trial), a 64-unit LSTM.
_LOCOMOTION_MAML: dict[str, Any] = {
    "n_steps_per_task": 4000,
    "envs_per_task": 20,
    "inner_lr": 0.1,
    "learning_rate": 1e-3,
    "meta_steps": 5,
    "gamma": 0.99,
    "gae_lambda": 1.0,
    "baseline": "linear",
    "normalize_advantage": True,
    "max_grad_norm": 1.0,
    "policy_kwargs": {"net_arch": [64, 64]},
}
_LOCOMOTION_RL2: dict[str, Any] = {
    "episodes_per_trial": 2,
    "explore_episodes": 1,
    "n_steps": 400,
    "batch_size": 4000,
    "n_epochs": 4,
    "learning_rate": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.97,
    "ent_coef": 0.0,
    "max_grad_norm": 1.0,
    "policy_kwargs": {"lstm_hidden_size": 64, "net_arch": [64], "shared_lstm": True, "enable_critic_lstm": False},
}

# Meta-World ML1 (horizon 500). MAML family: 20 tasks per meta-iteration, 10 episodes per task (5,000 steps;
# garage's ML1 MAML-TRPO settings: meta-batch 20, 10 episodes per task), inner step size 0.1 (ours); one
# meta-iteration 20 x 5,000 x 2 = 200,000 env steps. RL² family (ours): trials of 2 episodes (1 explore),
# 20 in parallel, 1,000-step rollouts (one trial). Held-out tasks: the benchmark's 50 test goals.
_ML1_MAML: dict[str, Any] = {**_LOCOMOTION_MAML, "n_steps_per_task": 5000, "envs_per_task": 10}

# E-MAML's exploration term is not importance-weighted, so it is valid only in the first meta epoch: where the
# MAML family takes ProMP's 5 meta steps, E-MAML takes 1, so in these suites E-MAML and MAML differ in meta
# steps as well (in the paper's Krazy World protocol both take 1).
_ONE_META_STEP: dict[str, dict[str, Any]] = {"emaml": {"meta_steps": 1}}
_ML1_RL2: dict[str, Any] = {**_LOCOMOTION_RL2, "n_steps": 1000, "batch_size": 5000}

# The tests' size: a few meta-updates of tiny models on short episodes.
_TINY_MAML: dict[str, Any] = {
    "n_steps_per_task": 40,
    "envs_per_task": 2,
    "meta_steps": 1,
    "policy_kwargs": {"net_arch": [8]},
}
_TINY_RL2: dict[str, Any] = {
    "episodes_per_trial": 2,
    "explore_episodes": 1,
    "n_steps": 40,
    "batch_size": 80,
    "n_epochs": 1,
    "policy_kwargs": {"lstm_hidden_size": 8, "net_arch": [8], "shared_lstm": True, "enable_critic_lstm": False},
}


def _tiny(
    description: str,
    maml: dict[str, Any] = _TINY_MAML,
    rl2: dict[str, Any] = _TINY_RL2,
    steps: tuple[int, int] = (320, 160),
    test_tasks: int = 2,
) -> Budget:
    """The tests' size: one or two meta-updates (``steps``: MAML family, RL² family) of tiny models, 1 seed."""
    return _sized(
        "tiny",
        dict(zip(("maml", "rl2"), steps, strict=True)),
        None,
        (0,),
        2,
        maml,
        rl2,
        test_tasks,
        random_episodes=1,
        eval_trials=1,
        description=description,
    )


def _sized(
    name: str,
    steps: int | dict[str, int],
    eval_interval: int | None,
    seeds: tuple[int, ...],
    tasks: int,
    maml: dict[str, Any],
    rl2: dict[str, Any],
    test_tasks: int | None = None,
    random_episodes: int = 5,
    eval_trials: int | dict[str, int] = 2,
    description: str | None = None,
    algo_hyperparameters: dict[str, dict[str, Any]] | None = None,
) -> Budget:
    """A budget of ``steps`` env steps a run (per family, or the same for both) evaluated every
    ``eval_interval`` (``None``: once, at the end), ``tasks`` training tasks (and as many held-out ones unless
    ``test_tasks``), ``eval_trials`` trials per held-out task (an int: the RL² family's; the MAML family's is 1),
    ``algo_hyperparameters`` one algorithm's replacements of its family's settings."""
    timesteps = steps if isinstance(steps, dict) else {"maml": steps, "rl2": steps}
    trials = eval_trials if isinstance(eval_trials, dict) else {"maml": 1, "rl2": eval_trials}
    return Budget(
        name=name,
        timesteps=timesteps,
        eval_interval=dict(timesteps) if eval_interval is None else {"maml": eval_interval, "rl2": eval_interval},
        seeds=seeds,
        n_train_tasks=tasks,
        n_test_tasks=tasks if test_tasks is None else test_tasks,
        random_episodes=random_episodes,
        eval_trials=trials,
        maml=maml,
        rl2=rl2,
        algo_hyperparameters=algo_hyperparameters or {},
        description=description or f"{timesteps['maml'] / 1e6:g} M env steps a run, {len(seeds)} seeds",
    )


#: the published configuration (``full``: the published budget) and two shorter ones
NAVIGATION_BUDGETS = {
    "tiny": _tiny(
        "two meta-updates of tiny models, 1 seed: checks that everything runs (seconds)",
        maml={
            **_NAVIGATION_MAML,
            "n_steps_per_task": 200,
            "pre_update_episodes": 2,
            "policy_kwargs": {"net_arch": [8]},
        },
        rl2={**_NAVIGATION_RL2, "n_steps": 200, "batch_size": 100, "n_epochs": 1},
        steps=(800, 400),
        test_tasks=3,
    ),
    **{
        name: _sized(
            name,
            steps,
            interval,
            seeds,
            20,
            _NAVIGATION_MAML,
            _NAVIGATION_RL2,
            test_tasks=40,
            random_episodes=10,
            eval_trials=10,
            description=description,
        )
        for name, steps, interval, seeds, description in [
            (
                "small",
                4_000_000,
                400_000,
                (0, 1),
                "the published configuration for 50 meta-iterations (4 M env steps a run), 2 seeds",
            ),
            (
                "full",
                40_000_000,
                2_000_000,
                (0, 1, 2),
                "the published budget: 500 meta-iterations of 80,000 env steps (40 M a run), 3 seeds",
            ),
        ]
    },
}

#: suite name -> suite (``python -m sb3_meta.experiments.benchmarks --suite NAME``)
SUITES: dict[str, Suite] = {
    "navigation": Suite(
        envs=("Navigation2D-v0",),
        budgets=NAVIGATION_BUDGETS,
        algos=("maml", "emaml"),
        source="Finn et al. 2017 (Section 5.3, Figure 4 left); pytorch-maml-rl configs/maml/2d-navigation.yaml",
    ),
    "locomotion": Suite(
        envs=("HalfCheetahVel-v0", "HalfCheetahDir-v0"),
        budgets={
            "tiny": _tiny("HalfCheetah with tiny models: checks that everything runs"),
            "small": _sized(
                "small",
                3_200_000,
                640_000,
                (0, 1),
                40,
                _LOCOMOTION_MAML,
                _LOCOMOTION_RL2,
                algo_hyperparameters=_ONE_META_STEP,
            ),
            "full": _sized(
                "full",
                32_000_000,
                1_600_000,
                (0, 1, 2),
                40,
                _LOCOMOTION_MAML,
                _LOCOMOTION_RL2,
                algo_hyperparameters=_ONE_META_STEP,
            ),
        },
        algos=("maml", "emaml", "rl2", "erl2"),
        source="Finn et al. 2017 (Section 5.3); the task definitions and MAML settings of ProMP's code "
        "(Rothfuss et al. 2019, jonasrothfuss/ProMP) on Gymnasium MuJoCo HalfCheetah v5, horizon 200",
        extra="mujoco",
    ),
    "metaworld-ml1": Suite(
        envs=("ML1-Reach-v0", "ML1-Push-v0", "ML1-PickPlace-v0"),
        budgets={
            "tiny": _tiny("Meta-World ML1 with tiny models: checks that everything runs"),
            "small": _sized(
                "small", 2_000_000, 400_000, (0, 1), 20, _ML1_MAML, _ML1_RL2, algo_hyperparameters=_ONE_META_STEP
            ),
            "full": _sized(
                "full", 20_000_000, 2_000_000, (0, 1, 2), 20, _ML1_MAML, _ML1_RL2, algo_hyperparameters=_ONE_META_STEP
            ),
        },
        algos=("maml", "emaml", "rl2", "erl2"),
        source="Yu et al. 2019 (Meta-World ML1), metaworld 3.x v3 tasks, horizon 500, held-out tasks from the "
        "benchmark's test goals; success rate reported",
        extra="metaworld",
        held_out_kwargs={"split": "test"},
    ),
}
