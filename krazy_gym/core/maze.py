"""Krazy Maze: perfect 20x20 mazes drawn from the task seed, their tasks and their (batched) transitions."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from krazy_gym.core.task import FrozenKeyed, check_moves
from krazy_gym.core.tiles import IDENTITY_MOVES

MIN_PATH, MAX_PATH = 5, 40


@dataclass(frozen=True, eq=False)
class MazeTask(FrozenKeyed):
    """One maze: ``walls`` (square bool array, the outer ring all wall), ``start``, ``goal`` and the moves.

    Immutable, picklable, equal when it describes the same maze and rules.
    """

    walls: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int]
    moves: tuple[tuple[int, int], ...] = IDENTITY_MOVES
    _key: bytes = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        walls = np.array(self.walls, dtype=bool, copy=True)
        if walls.ndim != 2 or walls.shape[0] != walls.shape[1]:
            raise ValueError(f"walls must be a square 2-D array, got shape {walls.shape}")
        walls.flags.writeable = False
        start, goal = (int(self.start[0]), int(self.start[1])), (int(self.goal[0]), int(self.goal[1]))
        for name, cell in (("start", start), ("goal", goal)):
            if not (0 <= cell[0] < walls.shape[0] and 0 <= cell[1] < walls.shape[0]) or walls[cell]:
                raise ValueError(f"the maze's {name} {cell} must be a free cell on the board")
        object.__setattr__(self, "walls", walls)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "moves", check_moves(self.moves))
        key = walls.tobytes() + np.array(start + goal + sum(self.moves, ()), np.int8).tobytes()
        object.__setattr__(self, "_key", key)

    @property
    def size(self) -> int:
        return int(self.walls.shape[0])

    def to_ascii(self) -> list[str]:
        rows = [["#" if wall else "." for wall in row] for row in self.walls]
        rows[self.goal[0]][self.goal[1]] = "G"
        rows[self.start[0]][self.start[1]] = "A"
        return ["".join(row) for row in rows]

    @classmethod
    def from_ascii(cls, rows: Sequence[str], dynamics: Iterable[Sequence[int]] | None = None) -> MazeTask:
        """A maze from text (``#`` wall, ``.`` free, ``G`` goal, ``A`` start)."""
        walls = np.array([[char == "#" for char in row] for row in rows])
        (start,) = [(r, row.index("A")) for r, row in enumerate(rows) if "A" in row]
        (goal,) = [(r, row.index("G")) for r, row in enumerate(rows) if "G" in row]
        return cls(walls, start, goal, IDENTITY_MOVES if dynamics is None else check_moves(dynamics))


class MazeBatch(list):
    """Mazes drawn together (a list of :class:`MazeTask`)."""

    def task(self, index: int) -> MazeTask:
        return self[index]

    def tasks(self) -> list[MazeTask]:
        return list(self)


@lru_cache(maxsize=16)
def _interior_neighbours(size: int) -> tuple[tuple[int, ...], ...]:
    """For every flat cell, its 4-neighbours that lie inside the outer wall ring."""
    table = []
    for cell in range(size * size):
        row, col = divmod(cell, size)
        table.append(
            tuple(
                (row + dr) * size + col + dc
                for dr, dc in IDENTITY_MOVES
                if 1 <= row + dr < size - 1 and 1 <= col + dc < size - 1
            )
        )
    return tuple(table)


def carve_perfect_maze(size: int, rng: np.random.Generator) -> np.ndarray:
    """A perfect maze on the interior of a ``size`` board: the free cells form a tree under 4-adjacency.

    Randomised growth: a wall cell next to exactly one free cell is carved, which adds one edge and no
    cycle; growth stops when no wall cell qualifies.
    """
    neighbours = _interior_neighbours(size)
    wall = [True] * (size * size)
    free_neighbours = [0] * (size * size)  # kept up to date as cells are carved
    first = int(rng.integers(1, size - 1)) * size + int(rng.integers(1, size - 1))
    frontier = [first]
    draws = iter(rng.random(8 * size * size).tolist())  # more than the growth can use: each cell enters <= 4 times
    while frontier:
        index = int(next(draws) * len(frontier))
        frontier[index], frontier[-1] = frontier[-1], frontier[index]
        cell = frontier.pop()
        if wall[cell] and (cell == first or free_neighbours[cell] == 1):
            wall[cell] = False
            for nbr in neighbours[cell]:
                free_neighbours[nbr] += 1
                if wall[nbr]:
                    frontier.append(nbr)
    return np.array(wall, dtype=bool).reshape(size, size)


def flat_distances(free: list[bool], size: int, start: int) -> dict[int, int]:
    """Shortest-path lengths (4-adjacency) from flat cell ``start`` to every free cell it reaches."""
    seen = {start: 0}
    queue = [start]
    for cell in queue:
        for nxt in (cell - size, cell + size, cell - 1, cell + 1):
            if free[nxt] and nxt not in seen:
                seen[nxt] = seen[cell] + 1
                queue.append(nxt)
    return seen


def distances(walls: np.ndarray, source: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Shortest-path lengths (4-adjacency) from ``source`` to every free cell it reaches."""
    size = walls.shape[0]
    found = flat_distances((~walls).reshape(-1).tolist(), size, source[0] * size + source[1])
    return {divmod(cell, size): dist for cell, dist in found.items()}


def generate_maze(size: int, rng: np.random.Generator, permute_dynamics: bool = False) -> MazeTask:
    """Draw a maze task: a perfect maze, a start and a goal 5 to 40 steps apart along the maze."""
    walls = carve_perfect_maze(size, rng)
    free_cells = np.flatnonzero(~walls)
    free = (~walls).reshape(-1).tolist()
    for start in free_cells[rng.permutation(len(free_cells))].tolist():
        goals = [cell for cell, dist in flat_distances(free, size, start).items() if MIN_PATH <= dist <= MAX_PATH]
        if goals:
            goal = goals[int(rng.integers(len(goals)))]
            break
    else:  # unreachable for size >= 7: a perfect maze there has paths of 5 steps
        raise RuntimeError(f"no maze cell pair {MIN_PATH}-{MAX_PATH} steps apart on a {size}x{size} board")
    moves = tuple(IDENTITY_MOVES[i] for i in rng.permutation(4)) if permute_dynamics else IDENTITY_MOVES
    return MazeTask(walls, divmod(start, size), divmod(goal, size), moves)
