"""Krazy Maze: perfect 20x20 mazes drawn from the task seed, their tasks and their (batched) transitions."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from krazy_gym.core.task import check_moves
from krazy_gym.core.tiles import IDENTITY_MOVES

MIN_PATH, MAX_PATH = 5, 40


@dataclass(frozen=True, eq=False)
class MazeTask:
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

    def __eq__(self, other: object) -> bool:
        return isinstance(other, MazeTask) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __getstate__(self) -> dict:
        return {"walls": np.array(self.walls), "start": self.start, "goal": self.goal, "moves": self.moves}

    def __setstate__(self, state: dict) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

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


def carve_perfect_maze(size: int, rng: np.random.Generator) -> np.ndarray:
    """A perfect maze on the interior of a ``size`` board: the free cells form a tree under 4-adjacency.

    Randomised growth: a wall cell next to exactly one free cell is carved, which adds one edge and no
    cycle; growth stops when no wall cell qualifies.
    """
    walls = np.ones((size, size), dtype=bool)
    first = (int(rng.integers(1, size - 1)), int(rng.integers(1, size - 1)))
    walls[first] = False
    steps = ((-1, 0), (1, 0), (0, -1), (0, 1))

    def interior_neighbours(cell: tuple[int, int]) -> list[tuple[int, int]]:
        return [
            (cell[0] + dr, cell[1] + dc)
            for dr, dc in steps
            if 1 <= cell[0] + dr < size - 1 and 1 <= cell[1] + dc < size - 1
        ]

    frontier = [cell for cell in interior_neighbours(first)]
    while frontier:
        index = int(rng.integers(len(frontier)))
        frontier[index], frontier[-1] = frontier[-1], frontier[index]
        cell = frontier.pop()
        if not walls[cell]:
            continue
        if sum(not walls[nbr] for nbr in interior_neighbours(cell)) == 1:
            walls[cell] = False
            frontier.extend(nbr for nbr in interior_neighbours(cell) if walls[nbr])
    return walls


def distances(walls: np.ndarray, source: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Shortest-path lengths (4-adjacency, identity moves) from ``source`` to every free cell reachable."""
    seen = {source: 0}
    queue = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in IDENTITY_MOVES:
            nxt = (r + dr, c + dc)
            if not walls[nxt] and nxt not in seen:
                seen[nxt] = seen[(r, c)] + 1
                queue.append(nxt)
    return seen


def generate_maze(size: int, rng: np.random.Generator, permute_dynamics: bool = False) -> MazeTask:
    """Draw a maze task: a perfect maze, a start and a goal 5 to 40 steps apart along the maze."""
    walls = carve_perfect_maze(size, rng)
    free = [(int(r), int(c)) for r, c in np.argwhere(~walls)]
    for start in (free[i] for i in rng.permutation(len(free))):
        goals = [cell for cell, dist in distances(walls, start).items() if MIN_PATH <= dist <= MAX_PATH]
        if goals:
            goal = goals[int(rng.integers(len(goals)))]
            break
    else:  # unreachable for size >= 5: a perfect maze there has paths of 5 steps
        raise RuntimeError(f"no maze cell pair {MIN_PATH}-{MAX_PATH} steps apart on a {size}x{size} board")
    moves = tuple(IDENTITY_MOVES[i] for i in rng.permutation(4)) if permute_dynamics else IDENTITY_MOVES
    return MazeTask(walls, start, goal, moves)
