"""The rollout-shape learning check of RL2 on KrazyWorld-v0: the paper experiment's full-budget RL² runs at
256 envs x 32 steps (same 8,192 env steps per update, same schedule) instead of 64 x 128, seeds 0-2, the first
16 evaluations (5.2 M env steps); then KrazyMaze-v0, seeds 0-1, the first 4 evaluations (1.3 M env steps), where
RL² learns fast (-2.5 to 0 within 1 M steps at 64 x 128). Run from the repository root:
``python results/rl2_shape_check/run_check.py world`` then ``... maze`` (each once: a second call continues the
runs by as many evaluations again); compare with ``results/paper/runs/KrazyWorld-v0/rl2`` and
``results/paper_maze_full/runs/KrazyMaze-v0/rl2``. A second argument names another output folder: the runs in
``256x32`` were made with oneDNN's LSTM (before the compiled one; ``SB3_META_NATIVE=0`` selects it), those
in ``256x32_compiled`` with the compiled LSTM (``sb3_meta/rl2/native_lstm.py``), those in
``256x32_compiled_step`` also with the compiled collection step, the compiled ``tanh`` and fused Adam."""

import dataclasses
import sys
from pathlib import Path

from sb3_meta.experiments.budgets import BUDGETS
from sb3_meta.experiments.experiment import run_experiment

full = BUDGETS["full"]
budget = dataclasses.replace(full, rl2={**full.rl2, "n_envs": 256, "n_steps": 32})
out = Path("results/rl2_shape_check") / (sys.argv[2] if len(sys.argv) > 2 else "256x32")
if sys.argv[1] == "world":
    run_experiment(budget, out, {"KrazyWorld-v0": "KrazyWorld-v0"}, ["rl2"], seeds=[0, 1, 2], max_evaluations=16)
else:
    run_experiment(budget, out, {"KrazyMaze-v0": "KrazyMaze-v0"}, ["rl2"], seeds=[0, 1], max_evaluations=4)
