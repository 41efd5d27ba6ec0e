"""Your own task distribution through the paper's protocol: a small env with ``sample_tasks`` / ``set_task``,
meta-trained with the four algorithms, evaluated on held-out tasks, written as CSV and figures.

python examples/custom_task_distribution.py [--budget default|tiny] [--out runs/hidden_goal]
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_meta.experiments import Budget, run_experiment


class HiddenGoalGridEnv(gym.Env):
    """A 5x5 grid whose goal cell is the task: the agent sees only its own cell, so it must search for the goal,
    then remember (RL²) or adapt to (MAML) where it was. +1 at the goal (the episode ends), -0.02 a step."""

    def __init__(self, size: int = 5, max_steps: int = 20) -> None:
        self.size, self.max_steps = size, max_steps
        self.observation_space = spaces.Box(0.0, 1.0, (size * size,), dtype=np.float32)
        self.action_space = spaces.Discrete(4)
        self.goal: tuple[int, int] | None = None

    # The task-distribution protocol: draw tasks from the env's seeded generator; fix the task of the following
    # episodes. This set_task takes effect at once; the library only changes tasks at resets, so that is fine.
    def sample_tasks(self, n: int) -> list[tuple[int, int]]:
        cells = self.np_random.integers(0, self.size * self.size - 1, size=n)  # every cell but the centre
        cells = cells + (cells >= self.size * self.size // 2)
        return [(int(cell) // self.size, int(cell) % self.size) for cell in cells]

    def set_task(self, task: tuple[int, int]) -> None:
        self.goal = task

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self.goal is None:
            self.goal = self.sample_tasks(1)[0]
        self.position, self.steps = (self.size // 2, self.size // 2), 0
        return self._observe(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        row, col = self.position
        drow, dcol = ((-1, 0), (1, 0), (0, -1), (0, 1))[int(action)]
        self.position = (min(max(row + drow, 0), self.size - 1), min(max(col + dcol, 0), self.size - 1))
        self.steps += 1
        reached = self.position == self.goal
        return self._observe(), (1.0 if reached else -0.02), reached, self.steps >= self.max_steps, {}

    def _observe(self) -> np.ndarray:
        observation = np.zeros(self.size * self.size, dtype=np.float32)
        observation[self.position[0] * self.size + self.position[1]] = 1.0
        return observation


parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--budget", choices=["default", "tiny"], default="default", help="tiny: seconds, for tests")
parser.add_argument("--out", type=Path, default=Path("runs/hidden_goal"))
args = parser.parse_args()

# A budget says how long each run is, how often it is evaluated, and the algorithms' hyperparameters.
if args.budget == "tiny":
    budget = Budget(
        name="tiny",
        timesteps={"maml": 160, "rl2": 128},
        eval_interval={"maml": 160, "rl2": 128},
        seeds=(0,),
        n_train_tasks=2,
        n_test_tasks=4,
        random_episodes=2,
        maml={"n_steps_per_task": 40, "envs_per_task": 2, "meta_steps": 1},
        rl2={"n_steps": 32, "batch_size": 64, "n_epochs": 1, "policy_kwargs": {"lstm_hidden_size": 8}},
    )
else:  # a few minutes on 2 cores: 32 tasks per meta-iteration, 64 held-out tasks, 2 seeds
    budget = Budget(
        name="default",
        timesteps={"maml": 320_000, "rl2": 160_000},
        eval_interval={"maml": 32_000, "rl2": 16_384},
        seeds=(0, 1),
        maml={"n_steps_per_task": 200, "envs_per_task": 4},
        rl2={"n_steps": 128, "batch_size": 1024, "n_epochs": 4, "policy_kwargs": {"lstm_hidden_size": 32}},
    )

# Any callable that makes the env works: run_experiment draws the held-out tasks from a separate seed,
# measures a random agent on them, trains and evaluates every (algorithm, seed), and resumes if re-run.
result = run_experiment(
    budget, args.out, envs={"HiddenGoalGrid": HiddenGoalGridEnv}, algos=["maml", "emaml", "rl2", "erl2"]
)
print(result.summary.read_text())
print("figures:", ", ".join(str(path) for path in result.figures))
