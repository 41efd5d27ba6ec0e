"""The sizes of the paper's experiment: how many env steps, seeds and evaluations, and the hyperparameters.

Every budget runs the protocol of Appendix C (``32`` training tasks per meta-iteration, ``64`` fixed held-out
test tasks, an evaluation every ``eval_interval`` env steps); they differ in length and, for ``tiny``, in the
size of everything so that the test suite can run it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sb3_meta.common.held_out import HELD_OUT_TASK_SEED
from sb3_meta.maml import EMAML, MAML, ProMP
from sb3_meta.rl2 import ERL2, RL2

#: algorithm name on the command line and in the CSV -> class
ALGORITHMS: dict[str, type[Any]] = {"maml": MAML, "emaml": EMAML, "promp": ProMP, "rl2": RL2, "erl2": ERL2}
#: the paper's four, what the paper command runs by default (ProMP only when named with --algos)
PAPER_ALGORITHMS = ("maml", "emaml", "rl2", "erl2")
#: algorithm name -> family ("maml": pre/post-update returns, "rl2": explore/exploit episodes)
FAMILIES = {"maml": "maml", "emaml": "maml", "promp": "maml", "rl2": "rl2", "erl2": "rl2"}
#: the paper's two task distributions
PAPER_ENVS = ("KrazyWorld-v0", "KrazyMaze-v0")
#: the task stream the held-out test tasks come from (``HELD_OUT_TASK_SEED``, 2_018_000_003, recorded in every
#: run.json as ``test_task_seed``); training envs are seeded with small seeds (seed + i)
TEST_TASK_SEED = HELD_OUT_TASK_SEED


@dataclass(frozen=True)
class Budget:
    """One size of the experiment.

    :param name: ``tiny``, ``small`` or ``full``
    :param timesteps: env steps per run, per family (pre- and post-update sampling both count)
    :param eval_interval: env steps between evaluations, per family; each chunk of training is rounded up to
        whole meta-iterations (MAML: ``n_tasks * n_steps_per_task * (inner_steps + 1)`` steps; RL²: one
        rollout, ``n_envs * n_steps`` steps), so the evaluations fall right after a meta-update
    :param seeds: the seeds run by default
    :param n_train_tasks: tasks per meta-iteration (paper: 32); RL² runs this many trials in parallel
    :param n_test_tasks: fixed held-out test tasks (paper: 64)
    :param random_episodes: episodes per held-out task of the random-agent reference
    :param eval_trials: trials per held-out task of each evaluation, per family (MAML family: independent
        adaptations from fresh samples; RL² family: whole trials), averaged per task
    :param maml: constructor arguments of ``MAML`` / ``EMAML`` (beyond ``n_tasks``)
    :param rl2: constructor arguments of ``RL2`` / ``ERL2`` (beyond ``n_envs``)
    :param algo_hyperparameters: algorithm name -> constructor arguments that replace its family's (e.g.
        E-MAML's ``meta_steps=1`` where the family takes ProMP's 5 meta steps)
    :param description: one line for ``--help`` and the logs
    """

    name: str
    timesteps: dict[str, int]
    eval_interval: dict[str, int]
    seeds: tuple[int, ...]
    n_train_tasks: int = 32
    n_test_tasks: int = 64
    random_episodes: int = 10
    eval_trials: dict[str, int] = field(default_factory=lambda: {"maml": 1, "rl2": 10})
    maml: dict[str, Any] = field(default_factory=dict)
    rl2: dict[str, Any] = field(default_factory=dict)
    algo_hyperparameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    description: str = ""

    def hyperparameters(self, algo: str) -> dict[str, Any]:
        """Constructor keyword arguments of ``algo`` (without ``policy``, ``env`` and ``seed``)."""
        own = self.algo_hyperparameters.get(algo, {})
        if FAMILIES[algo] == "maml":
            return {"n_tasks": self.n_train_tasks, "eval_freq": 0, **self.maml, **own}
        return {"n_envs": self.n_train_tasks, "eval_freq": None, **self.rl2, **own}

    def meta_iteration_steps(self, algo: str, overrides: Mapping[str, Any] | None = None) -> int:
        """Env steps of one meta-iteration (one meta-update) of ``algo`` under this budget, with ``overrides``
        replacing its constructor arguments."""
        hyper = {**self.hyperparameters(algo), **(overrides or {})}
        if FAMILIES[algo] == "maml":
            envs_per_task = hyper.get("envs_per_task") or hyper.get("pre_update_episodes") or 4
            per_task = hyper.get("n_steps_per_task", 500) // envs_per_task * envs_per_task
            return int(hyper["n_tasks"] * per_task * (hyper.get("inner_steps", 1) + 1))
        return int(hyper["n_envs"] * hyper.get("n_steps", 128))

    def schedule(self, algo: str) -> list[int]:
        """The env-step counts at which ``algo`` is evaluated, 0 (before training) included."""
        family = FAMILIES[algo]
        iteration = self.meta_iteration_steps(algo)
        chunk = max(1, -(-self.eval_interval[family] // iteration)) * iteration
        total = max(1, -(-self.timesteps[family] // iteration)) * iteration
        return [0, *range(chunk, total, chunk), total]

    def config(self, algo: str) -> dict[str, Any]:
        """What identifies a run of ``algo`` under this budget (checked when a run resumes)."""
        return {
            "budget": self.name,
            "schedule": self.schedule(algo),
            "n_test_tasks": self.n_test_tasks,
            "test_task_seed": TEST_TASK_SEED,
            "eval_trials": self.eval_trials[FAMILIES[algo]],
            "hyperparameters": self.hyperparameters(algo),
        }


# The MAML family. Set here: the paper's β = 1e-3 (``learning_rate``), entropy 1e-3 and max grad norm 1.0
# (Appendix B), a per-task pre-update budget of 8 episodes (the paper's "fewer than 10 trajectories":
# ``pre_update_episodes=8``, so 8 sub-envs of ``n_steps_per_task // 8 = 16`` steps per task, the inner step on the
# first episode of each; Krazy World episodes last 7 steps on average, 16 at the 99th percentile) and α = 0.5
# (``inner_lr``, the library's tuned default: meta-trained MAML then scores 1.8 times its untrained control after
# the same adaptation; an untrained policy with a larger step (α >= 4) still matches it; the measurements are in
# README.md here, "Why this configuration"). Left at MAML's defaults, which are the paper's: 1 inner VPG step,
# PPO meta-update with clip 0.2 and 1 meta epoch (``meta_steps=1``), GAE λ 0.997, γ 0.99, a linear baseline
# (the paper's vf coef 0). 32 tasks x 128 steps, pre and post: 8,192 env steps a meta-iteration.
_MAML_PAPER: dict[str, Any] = {
    "n_steps_per_task": 128,
    "pre_update_episodes": 8,
    "inner_lr": 0.5,
    "learning_rate": 1e-3,
    "ent_coef": 1e-3,
    "max_grad_norm": 1.0,
}

# The RL² family: PPO on whole trials of 5 episodes (3 explore), 64 trials in parallel (``n_envs=64``). Set here:
# the paper's β = 1e-3, entropy 1e-3, γ 0.99, GAE λ 0.997 and max grad norm 1.0, and for a 2-core CPU a 64-unit
# LSTM shared by actor and critic (``shared_lstm=True``: the critic reads the actor's LSTM state, detached, so it
# knows the trial's history; without it sb3-contrib gives the critic a feed-forward net of the observation only),
# 2 PPO epochs on minibatches of 2,048 steps and rollouts of 128 steps per trial env. Left at RL2's defaults: clip
# 0.2 (the paper's) and vf coef 0.5 (the paper's is 0, see the RL2 docstring). The LSTM's backward pass is most of
# the cost: 2 epochs ran about twice as fast as 4 (2.9k against 1.5k env steps/s on a loaded 2-core machine) for a
# slightly slower start on Krazy Maze (-0.38 against -0.04 after 390k steps). One rollout (a meta-iteration) is
# 64 envs x 128 steps = 8,192 env steps, about 3.6 trials per env (RL2's own rollout shape, chosen for speed with
# a learning check: see its docstring); 32 x 256 ran 1.3 times slower per env step (python -m
# sb3_meta.rl2.benchmark --config experiment --rl2-shape 64 128).
_RL2_PAPER: dict[str, Any] = {
    "episodes_per_trial": 5,
    "explore_episodes": 3,
    "n_envs": 64,
    "n_steps": 128,
    "batch_size": 2048,
    "n_epochs": 2,
    "learning_rate": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.997,
    "ent_coef": 1e-3,
    "max_grad_norm": 1.0,
    "policy_kwargs": {"lstm_hidden_size": 64, "shared_lstm": True, "enable_critic_lstm": False},
}

BUDGETS: dict[str, Budget] = {
    "tiny": Budget(
        name="tiny",
        # MAML family: 2 meta-iterations of 2 tasks x 96 steps, pre and post (384 env steps each). With 48 steps a
        # task, Krazy World's batches held no reward, E-MAML's term was 0 and E-MAML ended with MAML's weights.
        timesteps={"maml": 768, "rl2": 128},
        eval_interval={"maml": 384, "rl2": 128},
        seeds=(0,),
        n_train_tasks=2,
        n_test_tasks=4,
        random_episodes=2,
        maml={"n_steps_per_task": 96, "envs_per_task": 2, "meta_steps": 1, "policy_kwargs": {"net_arch": [8]}},
        rl2={
            "episodes_per_trial": 2,
            "explore_episodes": 1,
            "n_steps": 32,
            "batch_size": 64,
            "n_epochs": 1,
            "policy_kwargs": {"lstm_hidden_size": 8, "net_arch": [8], "shared_lstm": True, "enable_critic_lstm": False},
        },
        eval_trials={"maml": 1, "rl2": 2},
        description="a few meta-updates of tiny models, 1 seed: checks that everything runs (about a minute)",
    ),
    "small": Budget(
        name="small",
        timesteps={"maml": 1_600_000, "rl2": 1_600_000},
        eval_interval={"maml": 96_000, "rl2": 96_000},
        seeds=(0, 1),
        maml=_MAML_PAPER,
        rl2=_RL2_PAPER,
        description="the paper's protocol at 1/16 of its length (1.6 M env steps a run), 2 seeds (30-60 min)",
    ),
    "full": Budget(
        name="full",
        timesteps={"maml": 25_000_000, "rl2": 25_000_000},
        eval_interval={"maml": 320_000, "rl2": 320_000},
        seeds=(0, 1, 2, 3, 4),
        maml=_MAML_PAPER,
        rl2=_RL2_PAPER,
        description="the paper's scale, 25 M env steps per run, 5 seeds (about 8 h with --workers 2 on 2 cores)",
    ),
}
