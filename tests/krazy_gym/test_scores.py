"""Reference scores of the spec: random agents on Krazy World and Krazy Maze, shortest paths, perfect mazes."""

from collections import deque

import numpy as np

import krazy_gym
from krazy_gym import KrazyMazeEnv
from krazy_gym.core.maze import MAX_PATH, MIN_PATH, distances
from krazy_gym.core.tiles import IDENTITY_MOVES


def random_scores(env_id, episodes, n_envs=64, seed=0):
    venv = krazy_gym.make_vec_env(env_id, n_envs=n_envs, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    returns = []
    while len(returns) < episodes:
        _, _, dones, infos = venv.step(rng.integers(0, 4, n_envs))
        returns += [infos[i]["episode"]["r"] for i in np.flatnonzero(dones)]
    return np.array(returns[:episodes])


def test_uniform_random_agent_on_krazy_world_scores_in_the_spec_band():
    scores = random_scores("KrazyWorld-v0", episodes=4000)
    assert 0.03 <= scores.mean() <= 0.15, scores.mean()


def test_uniform_random_agent_on_the_maze_scores_below_minus_one():
    scores = random_scores("KrazyMaze-v0", episodes=2000)
    assert scores.mean() < -1.0, scores.mean()


def shortest_path_actions(task):
    """Buttons along a shortest path from the start to the goal, under the task's own moves."""
    size = task.size
    parents = {task.start: None}
    queue = deque([task.start])
    while queue:
        cell = queue.popleft()
        for button, (dr, dc) in enumerate(task.moves):
            nxt = (cell[0] + dr, cell[1] + dc)
            if 0 <= nxt[0] < size and 0 <= nxt[1] < size and not task.walls[nxt] and nxt not in parents:
                parents[nxt] = (cell, button)
                queue.append(nxt)
    actions, cell = [], task.goal
    while parents[cell] is not None:
        cell, button = parents[cell]
        actions.append(button)
    return actions[::-1]


def test_shortest_path_agent_on_the_maze_scores_above_point_eight():
    for dynamics in ("identity", "permute"):
        env = KrazyMazeEnv(dynamics=dynamics)
        env.reset(seed=3)
        scores = []
        for task in env.sample_tasks(200):
            env.reset(options={"task": task})
            total, terminated = 0.0, False
            for action in shortest_path_actions(task):
                _, reward, terminated, truncated, info = env.step(action)
                total += reward
            assert terminated and info["is_success"]
            scores.append(total)
        assert np.mean(scores) > 0.8


def test_every_maze_is_perfect_with_start_and_goal_5_to_40_steps_apart():
    env = KrazyMazeEnv(task_seed=0)
    for task in env.sample_tasks(400):
        walls = task.walls
        assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
        free = {(int(r), int(c)) for r, c in np.argwhere(~walls)}
        edges = sum(
            1 for r, c in free for dr, dc in ((1, 0), (0, 1)) if (r + dr, c + dc) in free
        )  # each undirected edge once
        reached = distances(walls, task.start)
        assert set(reached) == free, "the free cells are connected"
        assert edges == len(free) - 1, "a tree: exactly one path between any two cells"
        assert MIN_PATH <= reached[task.goal] <= MAX_PATH
        assert task.moves == IDENTITY_MOVES
    assert len({task.walls.tobytes() for task in env.sample_tasks(50)}) == 50


def test_mazes_wider_than_the_bit_rows_come_from_the_scalar_growth():
    from krazy_gym.core.maze import MAX_BIT_SIZE

    size = MAX_BIT_SIZE + 2
    for task in KrazyMazeEnv(size=size, task_seed=0).sample_tasks(2):
        free = {(int(r), int(c)) for r, c in np.argwhere(~task.walls)}
        edges = sum(1 for r, c in free for dr, dc in ((1, 0), (0, 1)) if (r + dr, c + dc) in free)
        reached = distances(task.walls, task.start)
        assert set(reached) == free and edges == len(free) - 1
        assert MIN_PATH <= reached[task.goal] <= MAX_PATH
    venv = krazy_gym.make_vec_env("KrazyMaze-v0", n_envs=2, seed=0, size=size)
    assert venv.reset().shape == (2, 9 + size * size)
    venv.step(np.zeros(2, dtype=int))
