"""Palette and dynamics permutations (krazy_world.md, "Task")."""

import numpy as np
import pytest

from krazy_gym import KrazyTask, KrazyWorldEnv, Tile
from krazy_gym.core.tiles import CHESS_JUMPS, IDENTITY_MOVES, N_TILES

LAYOUT = ["A.~.G", ".#...", "..E.X", "K.L..", "T...T"]


def rollout(task, actions, obs_mode="local"):
    env = KrazyWorldEnv(task=task, obs_mode=obs_mode, energy_budget=30)
    obs, info = env.reset(seed=0)
    observations, transitions = [obs], [info["agent_pos"]]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        transitions.append((info["agent_pos"], reward, terminated, truncated, info["tiles_entered"]))
        if terminated or truncated:
            break
    return np.array(observations), transitions


@pytest.mark.parametrize("obs_mode", ["local", "global", "image"])
def test_palette_changes_the_observation_but_never_the_transitions(obs_mode):
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, 40)
    plain_obs, plain = rollout(KrazyTask.from_ascii(LAYOUT), actions, obs_mode)
    for _ in range(5):
        palette = rng.permutation(N_TILES)
        obs, transitions = rollout(KrazyTask.from_ascii(LAYOUT, palette=palette), actions, obs_mode)
        assert transitions == plain
        assert not np.array_equal(obs, plain_obs)


def test_palette_shows_tile_t_as_code_p_of_t():
    palette = np.roll(np.arange(N_TILES), 2)  # P[t] = t - 2 mod 9
    env = KrazyWorldEnv(task=KrazyTask.from_ascii(["A.G", "...", "..."], palette=palette))
    obs, _ = env.reset()
    window = obs[: 9 * N_TILES].reshape(3, 3, N_TILES)
    assert window[1, 1].argmax() == palette[Tile.NORMAL]  # the agent's own cell
    assert window[0, 0].argmax() == palette[Tile.WALL]  # off the board reads as wall
    env2 = KrazyWorldEnv(task=KrazyTask.from_ascii(["AG.", "...", "..."], palette=palette))
    obs2, _ = env2.reset()
    assert obs2[: 9 * N_TILES].reshape(3, 3, N_TILES)[1, 2].argmax() == palette[Tile.GOAL]


def test_local_observation_layout():
    env = KrazyWorldEnv(task=KrazyTask.from_ascii(["....", ".A..", "..G.", "...."]), energy_budget=10)
    obs, _ = env.reset()
    assert obs.shape == (9 * N_TILES + 16 + 2,)
    assert obs[9 * N_TILES + 1 * 4 + 1] == 1.0 and obs[9 * N_TILES : 9 * N_TILES + 16].sum() == 1.0
    assert obs[-2] == 0.0 and obs[-1] == 1.0
    obs, *_ = env.step(1)  # down: the goal is now right of the agent
    assert obs[: 9 * N_TILES].reshape(3, 3, N_TILES)[1, 2].argmax() == Tile.GOAL
    assert obs[-1] == pytest.approx(0.9)


@pytest.mark.parametrize("seed", range(5))
def test_permute_dynamics_maps_buttons_as_the_task_says(seed):
    env = KrazyWorldEnv(size=10, dynamics="permute")
    task = env.sample_tasks(1)[0]
    assert sorted(task.moves) == sorted(IDENTITY_MOVES)
    empty = KrazyTask.from_ascii(["." * 5, "." * 5, "..A..", "." * 5, "." * 5], dynamics=task.moves)
    for button, (drow, dcol) in enumerate(task.moves):
        env = KrazyWorldEnv(task=empty)
        env.reset()
        *_, info = env.step(button)
        assert info["agent_pos"] == (2 + drow, 2 + dcol)


def test_identity_dynamics():
    task = KrazyWorldEnv(size=10, dynamics="identity").sample_tasks(1)[0]
    assert task.moves == IDENTITY_MOVES == ((-1, 0), (1, 0), (0, -1), (0, 1))


def test_chess_dynamics_draw_four_distinct_jumps():
    env = KrazyWorldEnv(dynamics="chess")
    env.reset(seed=3)
    for task in env.sample_tasks(50):
        assert len(set(task.moves)) == 4 and set(task.moves) <= set(CHESS_JUMPS)


def test_chess_jump_goes_straight_to_its_target():
    jumps = ((2, 0), (0, 2), (1, 1), (-1, -1))
    task = KrazyTask.from_ascii(["A....", ".....", "#X#..", ".....", "..G.."], dynamics=jumps)
    env = KrazyWorldEnv(task=task)
    env.reset()
    *_, info = env.step(2)  # (1, 1): jumps onto (1, 1) directly
    assert info["agent_pos"] == (1, 1) and info["tiles_entered"] == (Tile.NORMAL,)
    *_, terminated, _, info = env.step(0)  # (2, 0): lands on (3, 1), over the death tile at (2, 1)
    assert info["agent_pos"] == (3, 1) and not terminated


@pytest.mark.parametrize(
    "blocker, target_char",
    [("wall", "#"), ("lock", "L"), ("border", None)],
)
def test_chess_jumps_are_blocked_by_walls_locks_and_the_border(blocker, target_char):
    jumps = ((2, 0), (0, 2), (-2, 0), (0, -2))
    rows = ["A....", ".....", ".....", ".....", "....."]
    if target_char is not None:
        rows[2] = target_char + "...."
    env = KrazyWorldEnv(task=KrazyTask.from_ascii(rows, dynamics=jumps))
    env.reset()
    button = 0 if target_char is not None else 2  # (2, 0) onto the blocker, or (-2, 0) off the board
    *_, info = env.step(button)
    assert info["agent_pos"] == (0, 0) and info["tiles_entered"] == () and info["energy"] == 11


def test_chess_jump_onto_ice_repeats_the_jump():
    jumps = ((0, 2), (2, 0), (0, -2), (-2, 0))
    env = KrazyWorldEnv(task=KrazyTask.from_ascii(["A.~.~.G", *["......."] * 6], dynamics=jumps))
    env.reset()
    _, reward, *_, info = env.step(0)
    assert info["agent_pos"] == (0, 6) and reward == 1.0
    assert info["tiles_entered"] == (Tile.ICE, Tile.ICE, Tile.GOAL)


def test_same_task_same_episode_and_new_task_when_unfixed():
    env = KrazyWorldEnv()
    env.reset(seed=1)
    first = env.get_task()
    env.reset()
    assert env.get_task() != first  # unfixed: every reset draws
    env.set_task(first)
    for _ in range(3):
        env.reset()
        assert env.get_task() is first
    env.set_task(None)
    env.reset()
    assert env.get_task() != first
    env.reset(options={"task": first})
    env.reset()
    assert env.get_task() is first  # reset(options={"task": ...}) fixes it too
