"""Drawing valid Krazy World tasks from a random generator, by construction (no retry that can fail).

The generator first fixes the rules (dynamics, palette) and the walls (the L-shaped wall with its lock), then
picks the start, the key and the goals among cells that the task's own moves can reach on that bare board,
protects one shortest path to each of them, and only then scatters teleporters, death, ice and energy tiles
on cells off those paths (energy tiles, harmless, may lie on them). Death and ice never touch a protected
path and teleporters lie outside the locked region, so the key and every goal stay reachable under the real
rules (ice, teleporters, the lock once the key is held), whatever the seed.

Cells are flat row-major indices here; the searches use neighbour tables cached per move set.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from krazy_gym.core.task import KrazyTask
from krazy_gym.core.tiles import CHESS_JUMPS, IDENTITY_MOVES, N_TILES, Tile

DYNAMICS = ("identity", "permute", "chess")
NORMAL, WALL, GOAL, ICE, DEATH, LOCK, KEY, TELEPORTER, ENERGY = (int(tile) for tile in Tile)


@dataclass(frozen=True)
class BoardConfig:
    """What :func:`generate_task` draws: board size, tile counts and which rules are permuted.

    Fractions are of all ``size**2`` cells, rounded to whole tiles.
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
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"unknown dynamics {self.dynamics!r}; choose one of {DYNAMICS}")
        for name in ("n_goals", "n_teleporter_pairs", "min_goal_distance"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("death_fraction", "ice_fraction", "energy_fraction"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)}")
        if self.size < (5 if self.lock else 2):
            raise ValueError(f"board too small: size {self.size} < {5 if self.lock else 2} (lock={self.lock})")
        needed = self.fixed_tiles + self.scattered_tiles
        # One shortest path per goal and key stays free of death and ice: leave `size` cells for each.
        room = self.size * self.size - self.size * (self.n_goals + int(self.lock))
        if needed > room:
            raise ValueError(
                f"board too small for the requested tiles: a {self.size}x{self.size} board leaves room for about "
                f"{room} placed tiles once the paths to the goals are kept free, but {needed} are requested; "
                "lower the tile fractions or counts, or raise size"
            )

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


def draw_moves(dynamics: str, rng: np.random.Generator) -> tuple[tuple[int, int], ...]:
    if dynamics == "identity":
        return IDENTITY_MOVES
    if dynamics == "permute":
        return tuple(IDENTITY_MOVES[i] for i in rng.permutation(4))
    return tuple(CHESS_JUMPS[i] for i in rng.choice(len(CHESS_JUMPS), size=4, replace=False))


@lru_cache(maxsize=4096)
def neighbour_table(size: int, moves: frozenset[tuple[int, int]]) -> tuple[tuple[int, ...], ...]:
    """For every cell, the cells that one of ``moves`` lands on (on the board)."""
    table = []
    for cell in range(size * size):
        row, col = divmod(cell, size)
        table.append(
            tuple(
                (row + drow) * size + col + dcol
                for drow, dcol in sorted(moves)
                if 0 <= row + drow < size and 0 <= col + dcol < size
            )
        )
    return tuple(table)


@lru_cache(maxsize=64)
def corner_layout(size: int, side: int, corner: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """The region mask of a ``side``-square corner and the cells of the L-shaped wall closing it (elbow last)."""
    cells = [(r, c) for r in range(side) for c in range(side)]
    wall = [(side, c) for c in range(side)] + [(r, side) for r in range(side)] + [(side, side)]

    def flat(cell: tuple[int, int]) -> int:
        r, c = cell
        return (size - 1 - r if corner & 1 else r) * size + (size - 1 - c if corner & 2 else c)

    region = np.zeros(size * size, dtype=bool)
    region[[flat(cell) for cell in cells]] = True
    region.flags.writeable = False
    return region, tuple(flat(cell) for cell in wall)


@lru_cache(maxsize=1024)
def manhattan_ball(size: int, centre: int, radius: int) -> np.ndarray:
    rows, cols = np.divmod(np.arange(size * size), size)
    ball = np.abs(rows - centre // size) + np.abs(cols - centre % size) <= radius
    ball.flags.writeable = False
    return ball


def search(
    neighbours: tuple[tuple[int, ...], ...], blocked: list[bool], lock: int, lock_open: bool, source: int
) -> dict[int, int]:
    """Breadth-first search on a bare board: the parent of every reachable cell (-1 for ``source``)."""
    parents = {source: -1}
    queue = [source]
    for cell in queue:
        for nxt in neighbours[cell]:
            if nxt in parents or blocked[nxt] or (nxt == lock and not lock_open):
                continue
            parents[nxt] = cell
            queue.append(nxt)
    return parents


def path_to(parents: dict[int, int], target: int) -> list[int]:
    cells = []
    while target != -1:
        cells.append(target)
        target = parents[target]
    return cells


def _pick(rng: np.random.Generator, mask: np.ndarray, k: int) -> np.ndarray:
    cells = np.flatnonzero(mask)
    if len(cells) < k:
        raise RuntimeError(f"Krazy World generation found {len(cells)} free cells for {k} tiles; please report it")
    return cells[rng.permutation(len(cells))[:k]]


class _Picker:
    """Uniform picks without replacement from one random order of the cells, drawn once per task."""

    def __init__(self, rng: np.random.Generator, cells: int) -> None:
        self.order = rng.permutation(cells)

    def take(self, mask: np.ndarray, k: int) -> np.ndarray:
        chosen = self.order[mask[self.order]][:k]
        if len(chosen) < k:
            raise RuntimeError(f"Krazy World generation found {len(chosen)} free cells for {k} tiles; please report it")
        return chosen


@dataclass
class _Plan:
    """Where the start, key and goals go, and the cells kept free so that all of them stay reachable."""

    start: int
    key: int  # -1 without a lock
    goals: list[int]
    protected: np.ndarray


def _l_route(a: int, b: int, size: int, forbidden: list[bool]) -> list[int]:
    """An L-shaped path of unit moves from ``a`` to ``b`` avoiding ``forbidden`` cells: when both ends lie outside
    a corner square (what ``forbidden`` is here), one of the two L's always does."""
    (ra, ca), (rb, cb) = divmod(a, size), divmod(b, size)
    col_step, row_step = (1 if cb >= ca else -1), (1 if rb >= ra else -1)
    cols, rows = range(ca, cb + col_step, col_step), range(ra, rb + row_step, row_step)
    for route in (
        [ra * size + c for c in cols] + [r * size + cb for r in rows],  # along a's row, then b's column
        [r * size + ca for r in rows] + [rb * size + c for c in cols],  # along a's column, then b's row
    ):
        if not any(forbidden[cell] for cell in route):
            return route
    raise RuntimeError(f"no L-route from cell {a} to {b}")  # cannot happen outside a corner square


def _plan_unit_moves(config: BoardConfig, picker: _Picker, board: np.ndarray, region: np.ndarray, lock: int) -> _Plan:
    """Plan for dynamics whose buttons are the four unit moves in some order: the cells outside the walled
    corner are all connected, and the region opens through the lock, so short L-routes are valid paths."""
    size = config.size
    cells = size * size
    corner = region | (board == WALL) | (board == LOCK)  # the walled corner square
    corner_cells, outside_region = corner.tolist(), (~region).tolist()
    start = int(picker.take(~corner, 1)[0])
    protected = np.zeros(cells, dtype=bool)
    protected[start] = True
    key = -1
    candidates = (board == NORMAL) & _far_from(size, start, config.min_goal_distance)
    candidates[start] = False
    if config.lock:
        outside = ~corner
        outside[start] = False
        key = int(picker.take(outside, 1)[0])
        candidates[key] = False
        protected[_l_route(start, key, size, corner_cells)] = True
    goals: list[int] = []
    if config.lock and config.n_goals and (candidates & region).any():
        goals = picker.take(candidates & region, 1).tolist()
        candidates[goals] = False
    goals += picker.take(candidates, config.n_goals - len(goals)).tolist()
    if config.lock:
        near = [lock + step for step in (-size, size, -1, 1) if 0 <= lock + step < cells]
        door_in = next(c for c in near if region[c] and abs(c % size - lock % size) <= 1)
        door_out = next(c for c in near if not corner[c] and abs(c % size - lock % size) <= 1)
        protected[_l_route(key, door_out, size, corner_cells)] = True
    for goal in goals:
        if region[goal]:
            protected[_l_route(door_in, goal, size, outside_region)] = True
            protected[door_in] = True
        else:
            protected[_l_route(start, goal, size, corner_cells)] = True
    return _Plan(start, key, goals, protected)


def _far_from(size: int, cell: int, distance: int) -> np.ndarray:
    return ~manhattan_ball(size, cell, distance - 1) if distance > 0 else np.ones(size * size, dtype=bool)


def _plan_search(
    config: BoardConfig,
    rng: np.random.Generator,
    board: np.ndarray,
    region: np.ndarray,
    lock: int,
    moves: tuple[tuple[int, int], ...],
) -> _Plan:
    """Plan for any moves (chess jumps): breadth-first searches on the bare board find what can be reached.

    Start and key: the first pair, in a random order, from which enough goals (one locked in) can be reached;
    a few keys are tried per start, and the first pair reaching enough goals stands in if none reaches the
    region (possible for jumps that all lead away from it).
    """
    size = config.size
    cells = size * size
    neighbours = neighbour_table(size, frozenset(moves))
    blocked = (board == WALL).tolist()
    outside = np.flatnonzero((board == NORMAL) & ~region)
    choice = fallback = None
    for start in outside[rng.permutation(len(outside))].tolist():
        free = search(neighbours, blocked, lock, False, start)
        free_mask = np.zeros(cells, dtype=bool)
        free_mask[list(free)] = True
        far = _far_from(size, start, config.min_goal_distance)
        keys = np.flatnonzero(free_mask & (board == NORMAL) & ~region) if config.lock else np.array([-1])
        keys = keys[keys != start]
        for key in keys[rng.permutation(len(keys))[:4]].tolist():
            with_key = search(neighbours, blocked, lock, True, key) if key >= 0 else {}
            reach = free_mask.copy()
            reach[list(with_key)] = True
            reach &= far & (board == NORMAL)
            reach[[start, key] if key >= 0 else [start]] = False
            enough = int(reach.sum()) >= config.n_goals
            if enough and (not config.lock or config.n_goals == 0 or (reach & region).any()):
                choice = (start, key, free, with_key, reach)
                break
            if enough and fallback is None:
                fallback = (start, key, free, with_key, reach)
        if choice is not None:
            break
    choice = choice or fallback
    if choice is None:
        raise RuntimeError("Krazy World generation found no start from which the goals can be reached")
    start, key, free, with_key, reach = choice
    goals: list[int] = []
    if config.lock and config.n_goals and (reach & region).any():
        goals = _pick(rng, reach & region, 1).tolist()
        reach[goals] = False
    goals += _pick(rng, reach, config.n_goals - len(goals)).tolist()
    protected = np.zeros(cells, dtype=bool)
    protected[start] = True
    if key >= 0:
        protected[path_to(free, key)] = True
    for goal in goals:
        protected[path_to(free, goal) if goal in free else path_to(with_key, goal)] = True
    return _Plan(start, key, goals, protected)


def generate_task(config: BoardConfig, rng: np.random.Generator) -> KrazyTask:
    """Draw one valid task of ``config`` from ``rng``."""
    size = config.size
    cells = size * size
    moves = draw_moves(config.dynamics, rng)
    palette = tuple(rng.permutation(N_TILES).tolist()) if config.palette else tuple(range(N_TILES))
    board = np.zeros(cells, dtype=np.int8)
    region = np.zeros(cells, dtype=bool)
    lock = -1
    if config.lock:
        region, wall = corner_layout(size, config.region_side, int(rng.integers(4)))
        lock = wall[int(rng.integers(len(wall) - 1))]  # never the elbow, which touches no region cell
        board[list(wall)] = WALL
        board[lock] = LOCK
    picker = _Picker(rng, cells)
    if set(moves) == set(IDENTITY_MOVES):
        plan = _plan_unit_moves(config, picker, board, region, lock)
    else:
        plan = _plan_search(config, rng, board, region, lock, moves)
    if plan.key >= 0:
        board[plan.key] = KEY
    board[plan.goals] = GOAL

    open_cells = (board == NORMAL) & ~plan.protected
    teleporters = picker.take(open_cells & ~region, 2 * config.n_teleporter_pairs)
    board[np.sort(teleporters)] = TELEPORTER
    open_cells[teleporters] = False
    if lock >= 0:
        open_cells &= ~manhattan_ball(size, lock, 2)  # no death or ice near the lock
    for tile, fraction in ((DEATH, config.death_fraction), (ICE, config.ice_fraction)):
        placed = picker.take(open_cells, config.count(fraction))
        board[placed] = tile
        open_cells[placed] = False
    energy_cells = board == NORMAL
    energy_cells[plan.start] = False
    board[picker.take(energy_cells, config.count(config.energy_fraction))] = ENERGY
    return KrazyTask.trusted(board.reshape(size, size), divmod(plan.start, size), palette, moves)


__all__ = ["DYNAMICS", "BoardConfig", "generate_task"]
