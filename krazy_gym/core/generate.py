"""Drawing valid Krazy World tasks by construction (no retry that can fail), many tasks per numpy call.

A task is a deterministic function of one row of :func:`task_uniforms` uniform numbers from the task stream:
the row fixes the rules (dynamics, palette), the corner and lock of the L-shaped wall, and one random order of
the cells from which every placement takes the first cells that qualify. A batch of tasks is therefore one set
of numpy operations on a matrix of rows (:func:`generate_tasks`), and a seeded stream draws the same tasks
whether they are drawn one at a time or many at once (numpy fills ``random((n, k))`` in the order of ``n``
calls of ``random(k)``).

The generator first fixes the rules and the walls, then picks the start, the key and the goals among cells
that the task's own moves can reach on that bare board, protects one path to each of them, and only then
scatters teleporters, death, ice and energy tiles on cells off those paths (energy tiles, harmless, may lie on
them). Death and ice never touch a protected path and teleporters lie outside the locked region, so the key
and every goal stay reachable under the real rules (ice, teleporters, the lock once the key is held), whatever
the row. For unit moves (``identity``, ``permute``) the cells outside the walled corner are all connected and
the region opens through the lock, so the paths are L-shaped routes, computed for the whole batch at once;
``chess`` jumps need breadth-first searches on the bare board, run per task.

Cells are flat row-major indices here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any, NamedTuple

import numpy as np

from krazy_gym.core.dynamics import LayoutBatch, compile_tasks, ice_runs
from krazy_gym.core.plans import Plans, far_table, found, plan_search, plan_unit_moves
from krazy_gym.core.task import KrazyTask
from krazy_gym.core.tiles import CHESS_JUMPS, IDENTITY_MOVES, N_TILES, Tile
from krazy_gym.core.validation import board_config_values, check_board_room, check_choice

DYNAMICS = ("identity", "permute", "chess")
NORMAL, WALL, GOAL, ICE, DEATH, LOCK, KEY, TELEPORTER, ENERGY = (int(tile) for tile in Tile)


@dataclass(frozen=True)
class BoardConfig:
    """What :func:`generate_task` draws: board size, tile counts and which rules are permuted.

    Fractions are of all ``size**2`` cells, rounded to whole tiles. A configuration that some draw could not
    place is refused here (the rule: :mod:`krazy_gym.core.validation`).
    """

    size: int = 10
    n_goals: int = 3
    death_fraction: float = 0.15
    ice_fraction: float = 0.10
    energy_fraction: float = 0.10
    n_teleporter_pairs: int = 1
    lock: bool = True
    min_goal_distance: int = 2
    dynamics: str = "permute"
    palette: bool = True

    def __post_init__(self) -> None:
        check_choice("dynamics", self.dynamics, DYNAMICS)
        for name, value in board_config_values(self).items():
            object.__setattr__(self, name, value)
        check_board_room(self)

    def count(self, fraction: float) -> int:
        return int(round(fraction * self.size * self.size))

    @property
    def region_side(self) -> int:
        """Side of the square corner region that the lock closes off."""
        return max(2, min(3, self.size // 3))

    @property
    def fixed_tiles(self) -> int:
        walls = 2 * self.region_side + 1 if self.lock else 0
        return walls + int(self.lock) + self.n_goals + 2 * self.n_teleporter_pairs + 1

    @property
    def scattered_tiles(self) -> int:
        return sum(self.count(f) for f in (self.death_fraction, self.ice_fraction, self.energy_fraction))


# Columns of a task's row of uniforms: button moves (8, enough to choose 4 of the 8 chess jumps), palette,
# corner of the locked region, lock position in its wall, then one number per cell (their order).
_MOVES, _PALETTE = 0, 8
_CORNER = _PALETTE + N_TILES
_LOCK = _CORNER + 1
_ORDER = _LOCK + 1
_IDENTITY = np.array(IDENTITY_MOVES, dtype=np.int64)
_CHESS = np.array(CHESS_JUMPS, dtype=np.int64)


def drawn_in(task: KrazyTask) -> tuple[TaskBatch, int] | None:
    """The batch and row that ``task`` was built from by :meth:`TaskBatch.task`, else ``None``: a batched env
    takes its compiled row from the batch, compiled once for all its tasks, instead of compiling the task."""
    return task.__dict__.get("_drawn_in")


def task_uniforms(config: BoardConfig) -> int:
    """How many uniform numbers in [0, 1) one task of ``config`` is drawn from."""
    return _ORDER + config.size * config.size


@dataclass
class TaskBatch:
    """Tasks drawn together, as arrays; :meth:`task` builds one as a :class:`KrazyTask`."""

    boards: np.ndarray  # int8 [n, size, size], read-only
    starts: np.ndarray  # int64 [n]: flat cell of each start
    palettes: np.ndarray  # int64 [n, N_TILES]
    moves: np.ndarray  # int64 [n, 4, 2]: (drow, dcol) of each button
    extra: Any = None  # what an env attaches to the batch (its per-task data for resets)

    def __len__(self) -> int:
        return len(self.starts)

    @cached_property
    def layouts(self) -> LayoutBatch:
        """The batch compiled for stepping."""
        return compile_tasks(self.boards, self.starts, self.palettes, self.moves)

    @cached_property
    def runs(self) -> np.ndarray:
        """The :func:`~krazy_gym.core.dynamics.ice_runs` of :attr:`layouts` (what a batched env keeps besides)."""
        return ice_runs(self.layouts.boards, self.layouts.offsets)

    def task(self, index: int) -> KrazyTask:
        """Task ``index`` as a :class:`KrazyTask`, which remembers where it was drawn (:func:`drawn_in`)."""
        size = self.boards.shape[1]
        moves = self.moves[index].tolist()
        task = KrazyTask.trusted(
            self.boards[index],
            divmod(int(self.starts[index]), size),
            tuple(self.palettes[index].tolist()),
            tuple(map(tuple, moves)),
        )
        task.__dict__["_drawn_in"] = (self, index)  # not a field: not compared, hashed, pickled nor copied
        return task

    def tasks(self) -> list[KrazyTask]:
        return [self.task(index) for index in range(len(self))]


def corner_layout(size: int, side: int, corner: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """The region mask of a ``side``-square corner and the cells of the L-shaped wall closing it (elbow last)."""
    cells = [(r, c) for r in range(side) for c in range(side)]
    wall = [(side, c) for c in range(side)] + [(r, side) for r in range(side)] + [(side, side)]

    def flat(cell: tuple[int, int]) -> int:
        r, c = cell
        return (size - 1 - r if corner & 1 else r) * size + (size - 1 - c if corner & 2 else c)

    region = np.zeros(size * size, dtype=bool)
    region[[flat(cell) for cell in cells]] = True
    return region, tuple(flat(cell) for cell in wall)


class _LockTables(NamedTuple):
    region: np.ndarray  # bool [4 corners, cells]
    walls: np.ndarray  # int64 [4, wall cells], the elbow last
    door_in: np.ndarray  # int64 [4, wall cells - 1]: the region cell next to each possible lock
    door_out: np.ndarray  # int64 [4, wall cells - 1]: the cell outside the corner next to it


@lru_cache(maxsize=64)
def _lock_tables(size: int, side: int) -> _LockTables:
    cells = size * size
    regions, walls, doors_in, doors_out = [], [], [], []
    for corner in range(4):
        region, wall = corner_layout(size, side, corner)
        closed = region.copy()
        closed[list(wall)] = True
        door_in, door_out = [], []
        for lock in wall[:-1]:  # never the elbow, which touches no region cell
            near = [lock + step for step in (-size, size, -1, 1) if 0 <= lock + step < cells]
            door_in.append(next(c for c in near if region[c] and abs(c % size - lock % size) <= 1))
            door_out.append(next(c for c in near if not closed[c] and abs(c % size - lock % size) <= 1))
        regions.append(region)
        walls.append(wall)
        doors_in.append(door_in)
        doors_out.append(door_out)
    tables = _LockTables(np.array(regions), *(np.array(x, dtype=np.int64) for x in (walls, doors_in, doors_out)))
    for array in tables:
        array.flags.writeable = False
    return tables


def _take_mask(keys: np.ndarray, mask: np.ndarray, k: int, what: str) -> np.ndarray:
    """bool ``[n, cells]``: per row, the ``k`` cells of ``mask`` with the smallest ``keys`` (as :func:`_take`)."""
    masked = np.where(mask, keys, np.inf)
    kth = np.partition(masked, k - 1, axis=1)[:, k - 1 : k]
    if not np.isfinite(kth).all():
        found(np.array([-1]), what)
    return masked <= kth


def _draw_moves(dynamics: str, uniforms: np.ndarray) -> np.ndarray:
    if dynamics == "identity":
        return np.repeat(_IDENTITY[None], len(uniforms), axis=0)
    if dynamics == "permute":
        return _IDENTITY[np.argsort(uniforms[:, :4], axis=1)]
    return _CHESS[np.argsort(uniforms, axis=1)[:, :4]]


def generate_tasks(config: BoardConfig, uniforms: np.ndarray) -> TaskBatch:
    """The tasks of ``config`` that the rows of ``uniforms`` (``[n, task_uniforms(config)]``, in [0, 1)) fix."""
    uniforms = np.asarray(uniforms, dtype=np.float64)
    width = task_uniforms(config)
    if uniforms.ndim != 2 or uniforms.shape[1] != width:
        raise ValueError(f"uniforms must have shape (n, {width}) for this config, got {uniforms.shape}")
    size = config.size
    n, cells = len(uniforms), size * size
    rows = np.arange(n)
    moves = _draw_moves(config.dynamics, uniforms[:, _MOVES:_PALETTE])
    if config.palette:
        palettes = np.argsort(uniforms[:, _PALETTE:_CORNER], axis=1)
    else:
        palettes = np.repeat(np.arange(N_TILES)[None], n, axis=0)
    keys = uniforms[:, _ORDER:]  # the cells' random order: placements take the qualifying cells of least key
    board = np.zeros((n, cells), dtype=np.int8)
    region = np.zeros((n, cells), dtype=bool)
    lock = np.full(n, -1, dtype=np.int64)
    doors = None
    if config.lock:
        tables = _lock_tables(size, config.region_side)
        locks = tables.door_in.shape[1]
        corner = np.minimum((uniforms[:, _CORNER] * 4).astype(np.int64), 3)
        position = np.minimum((uniforms[:, _LOCK] * locks).astype(np.int64), locks - 1)
        region = tables.region[corner]
        walls = tables.walls[corner]
        board[rows[:, None], walls] = WALL
        lock = walls[rows, position]
        board[rows, lock] = LOCK
        doors = (tables.door_in[corner, position], tables.door_out[corner, position])
    if config.dynamics == "chess":
        per_task = [
            plan_search(config, np.argsort(keys[i]), board[i], region[i], int(lock[i]), moves[i]) for i in range(n)
        ]
        plans = Plans(
            np.array([plan[0] for plan in per_task], dtype=np.int64),
            np.array([plan[1] for plan in per_task], dtype=np.int64),
            np.array([plan[2] for plan in per_task], dtype=np.int64).reshape(n, config.n_goals),
            np.array([plan[3] for plan in per_task], dtype=bool).reshape(n, cells),
        )
    else:
        plans = plan_unit_moves(config, keys, board, region, doors)
    if config.lock:
        board[rows, plans.key] = KEY
    board[rows[:, None], plans.goals] = GOAL

    open_cells = (board == NORMAL) & ~plans.protected
    if config.n_teleporter_pairs:
        teleporters = _take_mask(keys, open_cells & ~region, 2 * config.n_teleporter_pairs, "teleporters")
        board[teleporters] = TELEPORTER
        open_cells &= ~teleporters
    if config.lock:
        open_cells &= far_table(size, 3)[lock]  # no death or ice near the lock
    for tile, fraction in ((DEATH, config.death_fraction), (ICE, config.ice_fraction)):
        if config.count(fraction):
            placed = _take_mask(keys, open_cells, config.count(fraction), Tile(tile).name.lower())
            board[placed] = tile
            open_cells &= ~placed
    if config.count(config.energy_fraction):
        energy_cells = board == NORMAL
        energy_cells[rows, plans.start] = False
        board[_take_mask(keys, energy_cells, config.count(config.energy_fraction), "energy")] = ENERGY
    boards = board.reshape(n, size, size)
    boards.flags.writeable = False
    return TaskBatch(boards, plans.start, palettes, moves)


def generate_task(config: BoardConfig, rng: np.random.Generator) -> KrazyTask:
    """Draw one valid task of ``config`` from ``rng`` (one row of :func:`task_uniforms` numbers)."""
    return generate_tasks(config, rng.random((1, task_uniforms(config)))).task(0)


__all__ = ["DYNAMICS", "BoardConfig", "TaskBatch", "generate_task", "generate_tasks", "task_uniforms"]
