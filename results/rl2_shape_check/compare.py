"""The rollout-shape learning check's table: RL² at 256 x 32 (this folder) against the experiment's 64 x 128 runs
(``results/paper``, ``results/paper_maze_full``), exploit return at the same evaluations, same seeds.
Run from the repository root: ``python results/rl2_shape_check/compare.py``."""

import csv
from pathlib import Path

import numpy as np

RUNS = {"256 x 32": Path("results/rl2_shape_check/256x32/runs")}
BASE = {"KrazyWorld-v0": Path("results/paper/runs"), "KrazyMaze-v0": Path("results/paper_maze_full/runs")}


def curve(folder: Path, column: str = "exploit_return") -> dict[int, float]:
    with open(folder / "evaluations.csv") as file:
        return {int(row["env_steps"]): float(row[column]) for row in csv.DictReader(file)}


for env, base in BASE.items():
    seeds = sorted(int(p.name.split("_")[1]) for p in (RUNS["256 x 32"] / env / "rl2").glob("seed_*"))
    print(f"\n{env}, seeds {seeds}: exploit return, mean over evaluations 1..last (then the last evaluation)")
    print("| seed | steps | untrained control | 64 x 128 | 256 x 32 | 256 x 32 - 64 x 128 |\n|---|---|---|---|---|---|")
    diffs = []
    for seed in seeds:
        new = curve(RUNS["256 x 32"] / env / "rl2" / f"seed_{seed}")
        old = curve(base / env / "rl2" / f"seed_{seed}")
        control = curve(RUNS["256 x 32"] / env / "rl2" / f"seed_{seed}", "untrained_return")[0]
        steps = sorted(new)[1:]
        a, b = np.mean([old[s] for s in steps]), np.mean([new[s] for s in steps])
        diffs.append(b - a)
        last = steps[-1]
        cells = [f"{seed}", f"{last:,}", f"{control:.3f}", f"{a:.3f} ({old[last]:.3f})", f"{b:.3f} ({new[last]:.3f})"]
        print("| " + " | ".join(cells) + f" | {b - a:+.3f} |")
    print(f"mean difference {np.mean(diffs):+.3f} over {len(diffs)} seeds (min {min(diffs):+.3f})")


def compare(new_runs: Path, old_runs: Path, new_label: str, old_label: str) -> None:
    """Both at 256 x 32, same seeds and evaluations: ``new_runs`` against ``old_runs``."""
    for env in BASE:
        seeds = sorted(int(p.name.split("_")[1]) for p in (new_runs / env / "rl2").glob("seed_*"))
        print(f"\n{env}, seeds {seeds}: 256 x 32, exploit return, mean over evaluations 1..last (then the last one)")
        print(f"| seed | steps | {old_label} | {new_label} | difference |\n|---|---|---|---|---|")
        diffs = []
        for seed in seeds:
            new = curve(new_runs / env / "rl2" / f"seed_{seed}")
            old = curve(old_runs / env / "rl2" / f"seed_{seed}")
            steps = sorted(new)[1:]
            a, b = np.mean([old[s] for s in steps]), np.mean([new[s] for s in steps])
            diffs.append(b - a)
            last = steps[-1]
            print(f"| {seed} | {last:,} | {a:.3f} ({old[last]:.3f}) | {b:.3f} ({new[last]:.3f}) | {b - a:+.3f} |")
        print(f"mean difference {np.mean(diffs):+.3f} over {len(diffs)} seeds (min {min(diffs):+.3f})")


# The compiled LSTM (sb3_meta/rl2/native_lstm.py) against oneDNN's; then the compiled collection step, the
# compiled tanh and fused Adam against the compiled LSTM alone.
COMPILED = Path("results/rl2_shape_check/256x32_compiled/runs")
compare(COMPILED, RUNS["256 x 32"], "compiled LSTM", "oneDNN LSTM")
compare(Path("results/rl2_shape_check/256x32_compiled_step/runs"), COMPILED, "compiled step", "compiled LSTM")
