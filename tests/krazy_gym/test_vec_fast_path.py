"""The default batched Krazy World step (one gather per table, ice runs, records built in one pass) against
single envs on the same tasks: every observation, reward, done and info, end-of-episode records included."""

import numpy as np
import pytest

import krazy_gym
from krazy_gym.core.dynamics import ICE, ice_runs

# Ice-heavy boards with a short time limit: long slides, keys, locks, teleporters and truncations all occur.
SLIPPERY = dict(ice_fraction=0.24, death_fraction=0.03, energy_budget=40, max_episode_steps=25)
CASES = [
    ("KrazyWorld-v0", {}),
    ("KrazyWorld-v0", SLIPPERY),
    ("KrazyWorld-Chess-v0", SLIPPERY),
    ("KrazyWorld-Global-v0", {}),
]


def expected_step(envs, actions, totals, lengths):
    """What the batched env must return, from the single envs (each reset at the end of its episode)."""
    observations, rewards, dones, infos = [], [], [], []
    for index, (env, action) in enumerate(zip(envs, actions.tolist(), strict=True)):
        obs, reward, terminated, truncated, info = env.step(action)
        totals[index] += reward
        lengths[index] += 1
        done = terminated or truncated
        record = {}
        if done:
            record = {
                "terminal_observation": obs,
                "TimeLimit.truncated": truncated and not terminated,
                "episode": {"r": float(totals[index]), "l": int(lengths[index])},
                "episode_stats": info["episode_stats"],
            }
            totals[index], lengths[index] = 0.0, 0
            obs, _ = env.reset()
        observations.append(obs)
        rewards.append(reward)
        dones.append(done)
        infos.append(record)
    return np.stack(observations), np.array(rewards, dtype=np.float32), np.array(dones), infos


def assert_same_info(batched, expected):
    assert list(batched) == list(expected)  # the same keys, in the same order
    if not expected:
        return
    terminal = batched["terminal_observation"]
    assert terminal.dtype == expected["terminal_observation"].dtype
    assert np.array_equal(terminal, expected["terminal_observation"])
    assert type(batched["TimeLimit.truncated"]) is bool
    assert batched["TimeLimit.truncated"] == expected["TimeLimit.truncated"]
    episode = batched["episode"]
    assert list(episode) == ["r", "l", "t"] and type(episode["t"]) is float
    assert (type(episode["r"]), type(episode["l"])) == (float, int)
    assert (episode["r"], episode["l"]) == (expected["episode"]["r"], expected["episode"]["l"])
    stats, expected_stats = batched["episode_stats"], expected["episode_stats"]
    assert list(stats) == list(expected_stats)
    for key, value in expected_stats.items():
        assert type(stats[key]) is type(value) and stats[key] == value, key


@pytest.mark.parametrize("fixed_tasks", [True, False])
@pytest.mark.parametrize(("env_id", "kwargs"), CASES)
def test_the_default_batched_step_equals_single_envs_on_the_same_tasks(env_id, kwargs, fixed_tasks):
    n_envs, seed = 24, 3
    batched = krazy_gym.make_vec_env(env_id, n_envs=n_envs, seed=seed, **kwargs)
    singles = [krazy_gym.make_vec_env(env_id, n_envs=1, **kwargs).envs[0] for _ in range(n_envs)]
    if fixed_tasks:
        tasks = krazy_gym.make_vec_env(env_id, n_envs=1, seed=99, **kwargs).env_method("sample_tasks", n_envs)[0]
        for index, (env, task) in enumerate(zip(singles, tasks, strict=True)):
            env.set_task(task)
            batched.env_method("set_task", task, indices=[index])
    first = [env.reset(seed=seed + index)[0] for index, env in enumerate(singles)]
    assert np.array_equal(batched.reset(), np.stack(first))
    totals, lengths = np.zeros(n_envs), np.zeros(n_envs, dtype=int)
    rng = np.random.default_rng(5)
    kept: list[tuple[np.ndarray, np.ndarray]] = []  # returned arrays a caller keeps, and their values then
    finished = truncations = slides = 0
    for _ in range(250):
        actions = rng.integers(0, 4, n_envs)
        runs = ice_runs(batched._board, batched._offsets)  # ice the agents slide over from where they stand
        obs, rewards, dones, infos = batched.step(actions)
        expected = expected_step(singles, actions, totals, lengths)
        assert obs.dtype == expected[0].dtype and np.array_equal(obs, expected[0])
        assert rewards.dtype == np.float32 and np.array_equal(rewards, expected[1])
        assert np.array_equal(dones, expected[2])
        for info, expected_info in zip(infos, expected[3], strict=True):
            assert_same_info(info, expected_info)
            if expected_info:
                kept.append((info["terminal_observation"], info["terminal_observation"].copy()))
        assert len({id(info) for info in infos}) == n_envs
        kept.append((obs, obs.copy()))
        finished += int(dones.sum())
        truncations += sum(info.get("TimeLimit.truncated", False) for info in infos)
        slides += int((runs.max(axis=(1, 2)) > 0).sum())
    assert finished > 100
    # later steps and resets never write into arrays already returned
    assert all(np.array_equal(array, copy) for array, copy in kept)
    if kwargs:
        assert truncations > 10 and slides > 0
    if fixed_tasks:
        assert batched.env_method("get_task") == tasks


def test_ice_runs_count_the_ice_tiles_ahead_of_every_ice_cell():
    venv = krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=8, seed=0, **SLIPPERY)
    venv.reset()
    boards, offsets = venv._board, venv._offsets
    runs = ice_runs(boards, offsets)
    assert runs.shape == (*boards.shape, 4)
    checked = 0
    for env, cell, button in np.ndindex(runs.shape):
        if boards[env, cell] != ICE:
            assert runs[env, cell, button] == 0
            continue
        length, ahead = 0, cell + offsets[env, button]
        while boards[env, ahead] == ICE:  # walking the board, one tile at a time
            length, ahead = length + 1, ahead + offsets[env, button]
        assert runs[env, cell, button] == length
        checked += length > 0
    assert checked > 10


def test_drawn_tasks_load_their_batch_rows_as_compiling_them_would(monkeypatch):
    """A task drawn in a batch brings the batch's compiled row (compiled once for the batch) to a batched env:
    the same arrays as compiling the task, for tasks of one batch, of two, and beside a task drawn in none."""
    import copy
    import pickle

    from krazy_gym.core.dynamics import compile_task_list
    from krazy_gym.core.generate import drawn_in
    from krazy_gym.vec_env import krazy_world

    env = krazy_gym.make_vec_env("KrazyWorld-v0", n_envs=1, seed=4, **SLIPPERY).envs[0]
    first, second = env.sample_tasks(5), env.draw_batch(7).tasks()
    batch, row = drawn_in(first[3])
    assert row == 3 and batch.task(3) == first[3] and drawn_in(second[6])[0] is not batch
    plain = pickle.loads(pickle.dumps(first[2]))  # nor pickled nor copied: a task is its fields
    assert plain == first[2] and drawn_in(plain) is None and drawn_in(copy.deepcopy(first[2])) is None
    expected = {
        "one batch": first,
        "two batches": [second[3], first[0], second[6], first[4]],
        "beside a task drawn in none": [first[1], plain],
    }
    compiled = {name: krazy_world._fields(compile_task_list(tasks)) for name, tasks in expected.items()}

    def refuse(tasks):
        raise AssertionError("tasks drawn in batches are not compiled one by one")

    for name, tasks in expected.items():
        if name != "beside a task drawn in none":
            monkeypatch.setattr(krazy_world, "compile_task_list", refuse)
        fields = krazy_world._task_fields(tasks)
        monkeypatch.undo()
        assert list(fields) == list(compiled[name]), name
        for key, array in compiled[name].items():
            assert fields[key].dtype == array.dtype and np.array_equal(fields[key], array), (name, key)
