"""The batched Krazy World env: ``n`` boards in one set of numpy arrays, stepped by one call."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from krazy_gym.core.dynamics import (
    Geometry,
    LayoutBatch,
    compile_task_list,
    geometry,
    ice_runs,
    step_many,
    visited_fraction,
)
from krazy_gym.core.generate import TaskBatch, drawn_in, generate_tasks, task_uniforms
from krazy_gym.core.observe import encode_global, encode_image, encode_local
from krazy_gym.core.task import KrazyTask
from krazy_gym.core.tiles import N_TILES, Tile
from krazy_gym.envs.krazy_world import KrazyWorldEnv
from krazy_gym.vec_env.base import TaskVecEnv


def _fields(layouts: LayoutBatch) -> dict[str, np.ndarray]:
    """The arrays a loaded task keeps, by name: the :class:`LayoutBatch` fields and their :func:`ice_runs`."""
    return {**layouts._asdict(), "runs": ice_runs(layouts.boards, layouts.offsets)}


def _batch_fields(batch: TaskBatch) -> dict[str, np.ndarray]:
    """:func:`_fields` of a whole batch of drawn tasks, compiled once per batch."""
    return {**batch.layouts._asdict(), "runs": batch.runs}


def _task_fields(tasks: list[KrazyTask]) -> dict[str, np.ndarray]:
    """:func:`_fields` of ``tasks``: their rows of the batches they were drawn in (compiled once per batch,
    ~40x cheaper per task than compiling one), or compiled here if one of them was not drawn in a batch."""
    groups: dict[int, tuple[TaskBatch, list[int], list[int]]] = {}  # by batch: the batch, its rows, their places
    for place, task in enumerate(tasks):
        source = drawn_in(task)
        if source is None:
            return _fields(compile_task_list(tasks))
        batch, row = source
        _, taken, places = groups.setdefault(id(batch), (batch, [], []))
        taken.append(row)
        places.append(place)
    parts = [(_batch_fields(batch), np.array(taken), places) for batch, taken, places in groups.values()]
    if len(parts) == 1:
        return {name: array.take(parts[0][1], axis=0) for name, array in parts[0][0].items()}
    order = np.argsort(np.concatenate([places for _, _, places in parts]), kind="stable")
    return {
        name: np.concatenate([fields[name].take(taken, axis=0) for fields, taken, _ in parts]).take(order, axis=0)
        for name in parts[0][0]
    }


class KrazyWorldVecEnv(TaskVecEnv):
    """Batched :class:`~krazy_gym.KrazyWorldEnv`: ``n`` boards stepped by one call of numpy operations.

    New tasks are drawn and compiled many per numpy call: the sub-envs of a reset that have no task drawn
    ahead each draw :attr:`refill` tasks ahead from their own streams, all of them in one batch, whose compiled
    rows wait in the vec env's arrays (each sub-env's stream stays what the single env with its seed draws).
    Each loaded task also keeps its :func:`~krazy_gym.core.dynamics.ice_runs`, so that a slide is one gather.
    Every ``step`` returns a fresh observation array (a caller may keep it; terminal observations are views of
    their own copied block).
    """

    envs: list[KrazyWorldEnv]  # type: ignore[assignment]
    #: Tasks each sub-env keeps drawn ahead after a refill.
    refill = 16

    def __init__(self, envs: Sequence[KrazyWorldEnv], seed: int | None = None, step_info: bool = False) -> None:
        super().__init__(envs, seed=seed, step_info=step_info)
        first = self.envs[0]
        if any(
            env._config != first._config or env.obs_mode != first.obs_mode or env.size != first.size
            for env in self.envs
        ):
            raise ValueError("all sub-envs of a KrazyWorldVecEnv must share one configuration")
        self.obs_mode = first.obs_mode
        self.energy_budget = first.energy_budget
        self.energy_replenish = first.energy_replenish
        self.geometry: Geometry = geometry(first.size)
        n, cells = self.num_envs, self.geometry.width**2
        self._loaded: list[KrazyTask | None] = [None] * n
        # Boards (true codes) and what observations show (palette codes), in one array each so that a reset
        # restores both in one operation.
        self._init_tiles = np.zeros((2, n, cells), dtype=np.int8)
        self._tiles = np.zeros((2, n, cells), dtype=np.int8)
        self._init_board, self._init_codes = self._init_tiles
        self._board, self._codes = self._tiles
        self._partner = np.zeros((n, cells), dtype=np.int32)
        self._offsets = np.zeros((n, 4), dtype=np.int64)
        self._runs = np.zeros((n, cells, 4), dtype=np.int8)  # ice_runs of each loaded task
        # The integer state in one array, so that a reset restores it in one operation; rows: position, energy,
        # goals collected, tile types visited (bits), has the key (0/1), N_TILES where it has the key (the row
        # offset of step_many's tables). `_initial` holds each row's value at an episode's start.
        self._state = np.zeros((6, n), dtype=np.int64)
        self._initial = np.zeros((6, n), dtype=np.int64)
        self._initial[1] = self.energy_budget
        self._initial[3] = 1 << int(Tile.NORMAL)  # the start tile counts as entered
        self._pos, self._energy, self._goals, self._visited, self._has_key, self._key_row = self._state
        self._present = np.zeros(n, dtype=np.int64)
        self._palette = np.zeros((n, N_TILES), dtype=np.int8)
        self._normal_codes = self._palette[:, Tile.NORMAL]  # a view: the code a consumed tile shows
        self._start = self._initial[0]  # a view: loading a task sets its start
        self._fixed_loaded = np.zeros(n, dtype=bool)
        # Boards that differ from their task's start (a tile was consumed, or a new task was loaded): a reset
        # restores only these.
        self._dirty = np.zeros(n, dtype=bool)
        # The first observation of each sub-env whose fixed task is loaded, valid until the task changes.
        self._first_obs = np.zeros((n, *self.observation_space.shape), dtype=self.observation_space.dtype)  # type: ignore[misc]
        self._first_obs_valid = np.zeros(n, dtype=bool)
        # Each sub-env's task as loaded, by LayoutBatch field, and the compiled tasks drawn ahead, per slot.
        self._slot_arrays = {
            "boards": self._init_board,
            "codes": self._init_codes,
            "partner": self._partner,
            "offsets": self._offsets,
            "runs": self._runs,
            "starts": self._start,
            "present_types": self._present,
            "palettes": self._palette,
        }
        self._ahead = {
            name: np.zeros((n, self.refill, *array.shape[1:]), dtype=array.dtype)
            for name, array in self._slot_arrays.items()
        }
        self._ahead_source: list[tuple[TaskBatch, int] | None] = [None] * n  # the batch and its first row

    def _touch(self, indices: np.ndarray) -> None:
        self._fixed_loaded[indices] = False
        self._first_obs_valid[indices] = False

    def _draw_ahead(self, indices: list[int]) -> None:
        """Sub-envs ``indices`` draw :attr:`refill` tasks ahead each from their own streams, in one batch, and
        their compiled rows wait in the ``_ahead`` arrays, slot ``i`` holding the ``i``-th."""
        envs = [self.envs[index] for index in indices]
        config = envs[0].config
        refill, width = self.refill, task_uniforms(config)
        batch = generate_tasks(config, np.concatenate([env.np_random.random((refill, width)) for env in envs]))
        fields = _batch_fields(batch)
        targets = np.array(indices)
        for name, array in self._ahead.items():
            values = fields[name]
            array[targets] = values.reshape(len(envs), refill, *values.shape[1:])
        for position, (index, env) in enumerate(zip(indices, envs, strict=True)):
            env.keep(batch, position * refill, (position + 1) * refill)
            self._ahead_source[index] = (batch, position * refill)

    def _load(self, indices: np.ndarray) -> None:
        # A sub-env whose fixed task is loaded needs no Python work; others take their next task.
        todo = indices[~self._fixed_loaded[indices]].tolist()
        if todo:
            self._dirty[todo] = True
            envs, sources, loaded = self.envs, self._ahead_source, self._loaded
            ahead: list[int] = []
            slots: list[int] = []
            dry: list[int] = []
            rest: list[int] = []
            for index in todo:
                env = envs[index]
                if env._fixed_task is None:
                    source = sources[index]
                    # The next row of what this vec env drew ahead for the sub-env: TaskEnv.next_row, inlined.
                    if (
                        source is not None
                        and env._kept is source[0]
                        and env._kept_rng is env._np_random
                        and env._kept_next < env._kept_stop
                    ):
                        row = env._kept_next
                        env._kept_next = row + 1
                        env._task_object, env._task_row = None, (source[0], row)
                        ahead.append(index)
                        slots.append(row - source[1])
                        loaded[index] = None
                        continue
                    if not env.kept_count():
                        dry.append(index)
                        continue
                rest.append(index)
            if dry:
                self._draw_ahead(dry)
                for index in dry:
                    env = envs[index]
                    batch, row = env._advance_task()  # type: ignore[misc]
                    ahead.append(index)
                    slots.append(row - sources[index][1])  # type: ignore[index]
                    loaded[index] = None
            others: list[tuple[int, KrazyTask]] = []  # fixed tasks, and tasks the sub-env drew itself
            for index in rest:
                env = envs[index]
                if env._advance_task() is None:
                    self._fixed_loaded[index] = True
                    if env._fixed_task is not loaded[index]:
                        others.append((index, env._fixed_task))
                        loaded[index] = env._fixed_task
                    continue
                loaded[index] = None
                others.append((index, env._task))
            if ahead:
                targets = np.array(ahead)
                rows = targets * self.refill + np.array(slots)  # one flat row index: cheaper than two
                for name, array in self._ahead.items():
                    self._slot_arrays[name][targets] = array.reshape(-1, *array.shape[2:]).take(rows, axis=0)
            if others:
                targets = np.array([index for index, _ in others])
                fields = _task_fields([task for _, task in others])
                for name, array in self._slot_arrays.items():
                    array[targets] = fields[name]
        # take() gathers faster than fancy indexing does
        dirty = indices[self._dirty.take(indices)]
        if len(dirty):
            self._tiles[:, dirty] = self._init_tiles.take(dirty, axis=1)
            self._dirty[dirty] = False
        self._state[:, indices] = self._initial.take(indices, axis=1)

    def _first_observations(self, indices: np.ndarray) -> np.ndarray:
        # An episode of a fixed task starts from the same state every time: its first observation is kept.
        if self._first_obs_valid.take(indices).all():
            return self._first_obs.take(indices, axis=0)
        obs = self._observe(indices)
        fixed = self._fixed_loaded[indices]
        self._first_obs[indices[fixed]] = obs[fixed]
        self._first_obs_valid[indices[fixed]] = True
        return obs

    def _advance(self, actions: np.ndarray, infos: list[dict[str, Any]] | None) -> tuple[np.ndarray, np.ndarray]:
        entered: list[list[int]] | None = [[] for _ in range(self.num_envs)] if infos is not None else None
        result = step_many(
            self._board,
            self._partner,
            self._offsets,
            self._pos,
            self._has_key,
            self._energy,
            actions,
            self.energy_replenish,
            self._runs,
            entered,
            self._key_row,
        )
        if len(result.consumed):
            self._codes.reshape(-1)[result.consumed_at] = self._normal_codes.take(result.consumed)
            self._dirty[result.consumed] = True
        self._visited |= result.visited
        np.add(self._goals, result.reward, out=self._goals, casting="unsafe")
        self._died = result.died
        if infos is not None and entered is not None:
            for index, info in enumerate(infos):
                info.update(self._reset_info(index))
                info["tiles_entered"] = tuple(entered[index])
                info["death_tile"] = bool(result.died[index])
        return result.reward, result.died | (self._energy <= 0)

    def _observe(self, indices: np.ndarray | None = None) -> np.ndarray:
        select = slice(None) if indices is None else indices
        codes, pos = self._codes[select], self._pos[select]
        assert self.geometry is not None
        if self.obs_mode == "image":
            return encode_image(codes, pos, self.geometry)
        encode = encode_local if self.obs_mode == "local" else encode_global
        return encode(codes, pos, self._has_key[select], self._energy[select], self.energy_budget, self.geometry)

    def _reset_info(self, index: int) -> dict[str, Any]:
        assert self.geometry is not None
        cell = int(self.geometry.padded_to_cell[self._pos[index]])
        size = self.geometry.size
        return {
            "agent_pos": (cell // size, cell % size),
            "energy": int(self._energy[index]),
            "has_key": bool(self._has_key[index]),
        }

    def _final_values(self, indices: np.ndarray, terminated: np.ndarray) -> list[Any]:
        stats = np.empty((3, len(indices)))  # one row per statistic, converted to Python floats in one call
        stats[0] = self._goals.take(indices)
        stats[1] = self._died.take(indices)
        stats[2] = visited_fraction(self._visited.take(indices), self._present.take(indices))
        return [
            {"goals": goals, "death_tile_deaths": deaths, "tile_types_visited": visited}
            for goals, deaths, visited in zip(*stats.tolist(), strict=True)
        ]

    def board(self, index: int) -> np.ndarray:
        """The current board of sub-env ``index`` (true codes; consumed tiles are normal)."""
        assert self.geometry is not None
        size = self.geometry.size
        return self._board[index, self.geometry.cell_to_padded].reshape(size, size)

    def _render(self, index: int) -> np.ndarray:
        from krazy_gym.core.observe import paint
        from krazy_gym.envs.krazy_world import RENDER_TILE_PIXELS

        assert self.geometry is not None
        cell = self.geometry.padded_to_cell[self._pos[index : index + 1]]
        return paint(self.board(index)[None], cell, RENDER_TILE_PIXELS)[0]
