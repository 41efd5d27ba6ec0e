"""Main job of the README's quick start: a uniform-random agent on Krazy World, its score, a rendered board.

python examples/quickstart.py [--episodes 2000] [--out quickstart]
"""

import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import krazy_gym

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--episodes", type=int, default=2000)
parser.add_argument("--out", type=Path, default=Path("quickstart"))
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)

# A random agent on 64 boards at once, each episode a new task (board, palette and dynamics re-drawn).
venv = krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=64, seed=0)
venv.reset()
rng = np.random.default_rng(0)
scores = []
while len(scores) < args.episodes:
    _, _, dones, infos = venv.step(rng.integers(0, 4, venv.num_envs))
    scores += [infos[i]["episode_stats"]["goals"] for i in np.flatnonzero(dones)]
scores = np.array(scores[: args.episodes])
print(f"uniform random agent on KrazyWorld-v0: {scores.mean():.3f} goals per episode over {len(scores)} episodes")
print("(paper: random 0.05, DQN trained on each test board 1.2, human 2.7)")

frame = venv.get_images()[0]
plt.imsave(args.out / "krazy_world_board.png", frame)
print(f"rendered board saved to {args.out / 'krazy_world_board.png'}")
