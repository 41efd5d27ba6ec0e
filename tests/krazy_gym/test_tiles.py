"""Every tile's effect, on hand-written layouts (krazy_world.md, "Tiles" and "Energy")."""

import numpy as np
import pytest

from krazy_gym import KrazyTask, KrazyWorldEnv, Tile

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3


def make_env(rows, energy_budget=20, energy_replenish=8, **task_kwargs):
    task = KrazyTask.from_ascii(rows, **task_kwargs)
    env = KrazyWorldEnv(task=task, energy_budget=energy_budget, energy_replenish=energy_replenish)
    obs, info = env.reset(seed=0)
    return env, info


def run(env, actions):
    out = []
    for action in actions:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            break
    return out


def test_normal_and_wall():
    env, info = make_env(["A.#", "...", "..."], energy_budget=5)
    assert info["agent_pos"] == (0, 0)
    _, reward, terminated, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 1) and reward == 0 and not terminated
    assert info["tiles_entered"] == (Tile.NORMAL,)
    _, _, _, _, info = env.step(RIGHT)  # into the wall: blocked, energy still spent
    assert info["agent_pos"] == (0, 1) and info["tiles_entered"] == () and info["energy"] == 3
    _, _, _, _, info = env.step(UP)  # off the board: blocked
    assert info["agent_pos"] == (0, 1) and info["energy"] == 2


def test_goal_is_collected_once_and_turns_normal():
    env, _ = make_env(["AG.", "...", "..."])
    _, reward, terminated, _, info = env.step(RIGHT)
    assert reward == 1.0 and not terminated and info["tiles_entered"] == (Tile.GOAL,)
    env.step(LEFT)
    _, reward, _, _, info = env.step(RIGHT)
    assert reward == 0.0 and info["tiles_entered"] == (Tile.NORMAL,)
    assert env.board()[0, 1] == Tile.NORMAL


def test_ice_slide_ends_on_first_non_ice_tile_and_takes_its_effect():
    env, _ = make_env(["A~~G.", ".....", ".....", ".....", "....."])
    _, reward, _, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 3)
    assert info["tiles_entered"] == (Tile.ICE, Tile.ICE, Tile.GOAL)
    assert reward == 1.0
    assert info["energy"] == 19  # the slide is free


def test_ice_slide_stops_on_the_ice_before_a_blocked_move():
    env, _ = make_env(["A~~#.", ".....", ".....", ".....", "...~~"])
    _, _, _, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 2) and info["tiles_entered"] == (Tile.ICE, Tile.ICE)
    env2, _ = make_env(["....", "....", "....", ".A~~"])
    _, _, _, _, info = env2.step(RIGHT)  # the border blocks
    assert info["agent_pos"] == (3, 3)


def test_ice_slide_into_death_kills():
    env, _ = make_env(["A~X", "...", "..."])
    _, reward, terminated, _, info = env.step(RIGHT)
    assert terminated and reward == 0 and info["death_tile"]
    assert info["tiles_entered"] == (Tile.ICE, Tile.DEATH)
    assert info["episode_stats"]["death_tile_deaths"] == 1.0


def test_ice_slide_stops_before_a_lock_without_key_and_crosses_it_with_key():
    env, _ = make_env(["A~L.", "....", "....", "...."])
    _, _, _, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 1)
    env, _ = make_env(["KA~L", "....", "....", "...."])
    env.step(LEFT)
    env.step(RIGHT)  # back onto the start cell
    _, _, _, _, info = env.step(RIGHT)
    assert info["has_key"] and info["agent_pos"] == (0, 3)
    assert info["tiles_entered"] == (Tile.ICE, Tile.LOCK)


def test_lock_blocks_until_the_key_is_taken_and_stays_a_lock():
    env, _ = make_env(["KAL.", "....", "....", "...."])
    _, _, _, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 1) and not info["has_key"]
    _, _, _, _, info = env.step(LEFT)
    assert info["has_key"] and info["tiles_entered"] == (Tile.KEY,)
    assert env.board()[0, 0] == Tile.NORMAL
    env.step(RIGHT)
    _, _, _, _, info = env.step(RIGHT)
    assert info["agent_pos"] == (0, 2) and info["tiles_entered"] == (Tile.LOCK,)
    env.step(RIGHT)
    assert env.board()[0, 2] == Tile.LOCK


def test_teleporters_pair_in_reading_order():
    rows = ["AT.T.", ".....", "T...T", ".....", "....."]
    env, _ = make_env(rows)
    _, _, _, _, info = env.step(RIGHT)  # 1st teleporter -> 2nd
    assert info["agent_pos"] == (0, 3) and info["tiles_entered"] == (Tile.TELEPORTER,)
    env.step(DOWN)
    _, _, _, _, info = env.step(UP)  # back onto the 2nd -> the 1st, no chaining
    assert info["agent_pos"] == (0, 1)
    env, _ = make_env(["A....", "T....", "....T", ".....", "....."])
    _, _, _, _, info = env.step(DOWN)  # 1st with 2nd in reading order: (1, 0) <-> (2, 4)
    assert info["agent_pos"] == (2, 4)


def test_teleport_does_not_slide_on():
    env, _ = make_env(["A~T..", ".....", "...T~", ".....", "....."])
    _, _, _, _, info = env.step(RIGHT)  # slide into the teleporter, arrive on its partner and stop
    assert info["agent_pos"] == (2, 3) and info["tiles_entered"] == (Tile.ICE, Tile.TELEPORTER)


@pytest.mark.parametrize("budget", [1, 4, 7])
def test_energy_runs_out_after_exactly_the_budget_blocked_moves_included(budget):
    env, _ = make_env(["A#..", "....", "....", "...."], energy_budget=budget)
    for step in range(1, budget + 1):
        action = RIGHT if step % 2 else DOWN  # a blocked move, then real moves
        _, _, terminated, truncated, info = env.step(action if step > 1 else RIGHT)
        assert info["energy"] == budget - step
        assert terminated == (step == budget) and not truncated
    assert "episode_stats" in info and info["episode_stats"]["death_tile_deaths"] == 0.0


def test_energy_tile_adds_the_replenish_amount_and_is_consumed():
    env, _ = make_env(["AE..", "....", "....", "...."], energy_budget=3, energy_replenish=5)
    _, _, terminated, _, info = env.step(RIGHT)
    assert info["energy"] == 3 - 1 + 5 and not terminated
    assert env.board()[0, 1] == Tile.NORMAL
    _, _, _, _, info = env.step(LEFT)
    env.step(RIGHT)
    assert info["energy"] == 6  # no second refill


def test_energy_on_the_last_unit_saves_the_episode():
    env, _ = make_env(["A.E.", "....", "....", "...."], energy_budget=2, energy_replenish=1)
    env.step(RIGHT)
    _, _, terminated, _, info = env.step(RIGHT)  # cost first, then the tile's effect, then the check
    assert not terminated and info["energy"] == 1


def test_death_terminates_with_zero_reward():
    env, _ = make_env(["AX.", "...", "..."])
    _, reward, terminated, truncated, info = env.step(RIGHT)
    assert terminated and not truncated and reward == 0.0 and info["death_tile"]


def test_truncation_after_max_episode_steps():
    env = KrazyWorldEnv(task=KrazyTask.from_ascii(["A.", ".."]), energy_budget=100, max_episode_steps=5)
    env.reset()
    results = run(env, [RIGHT, LEFT] * 5)
    assert len(results) == 5 and results[-1][3] and not results[-1][2]
    assert "episode_stats" in results[-1][4]


def test_episode_stats_tile_types_visited():
    # Types present (walls excluded): normal, goal, ice, energy -> 4; visited: normal (start), ice, goal.
    env, _ = make_env(["A~G", "E..", "##."], energy_budget=3)
    env.step(RIGHT)  # slide over ice onto the goal
    env.step(UP)  # blocked
    *_, info = env.step(UP)  # blocked; the energy is spent
    stats = info["episode_stats"]
    assert stats["goals"] == 1.0 and stats["death_tile_deaths"] == 0.0
    assert stats["tile_types_visited"] == pytest.approx(3 / 4)


def test_ansi_shows_true_tiles_agent_and_consumed_tiles():
    task = KrazyTask.from_ascii(["AG.", "~X.", "E#K"], palette=list(np.roll(np.arange(9), 3)))
    env = KrazyWorldEnv(task=task, render_mode="ansi")
    env.reset()
    assert env.render() == "AG.\n~X.\nE#K\n"
    env.step(RIGHT)
    assert env.render() == ".A.\n~X.\nE#K\n"
