"""Checks of what users hand to krazy_gym: arguments, actions, text layouts, maze walls and board configurations.

Every check raises ``TypeError`` (wrong kind of value) or ``ValueError`` (right kind, wrong value) with a
message that names the argument and says what it accepts; the entry points (env constructors, ``step``,
``set_task``, the task classes, :class:`~krazy_gym.core.generate.BoardConfig`) call them, so that nothing bad
reaches the numpy code.

Board configurations are checked for room before any task is drawn (:func:`check_board_room`): a configuration
is accepted only if the draws of the generator can place what it asks for. The rule has three parts. Goals:
under unit moves, whichever cell the start is, enough normal cells (the key aside) lie at Manhattan distance
``>= min_goal_distance`` from it (exact); under ``chess`` jumps, for every set of four jumps some start reaches
that many such cells with the lock shut (a lower bound of what the generator finds). Death and ice tiles keep
Manhattan distance 3 from the lock and stay off the teleporters and the paths kept free to the key and the
goals: whichever wall cell the lock is, the cells far from it must hold them once :func:`path_allowance`
cells are left for the paths (an estimate, checked against sampled draws). And all tiles fit on the board
(the room check that predates this module, kept as it was).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Iterable, Sequence
from functools import lru_cache
from itertools import combinations
from typing import Any

import numpy as np

from krazy_gym.core.tiles import CHESS_JUMPS

#: Actions of the krazy_gym envs: four buttons.
N_ACTIONS = 4
#: Manhattan distance from the lock inside which no death or ice tile lies (krazy_world.md).
LOCK_CLEARANCE = 3


# --- plain arguments ---------------------------------------------------------------------------------------------
def check_int(name: str, value: Any, minimum: int | None = None) -> int:
    """``value`` as a Python ``int`` (numpy integers accepted; bools, floats and strings refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def check_real(name: str, value: Any) -> float:
    """``value`` as a finite Python ``float`` (integers accepted; bools, strings, NaN and infinities refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value}")
    return value


def check_fraction(name: str, value: Any) -> float:
    """A number in [0, 1)."""
    value = check_real(name, value)
    if not 0.0 <= value < 1.0:
        raise ValueError(f"{name} must lie in [0, 1), got {value}")
    return value


def check_flag(name: str, value: Any) -> bool:
    """``True`` or ``False`` (numpy bools accepted)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {tuple(choices)}")
    return value


def check_seed(name: str, value: Any) -> int | None:
    """``None`` or an integer >= 0, as numpy's generators take."""
    return None if value is None else check_int(name, value, minimum=0)


# --- actions -----------------------------------------------------------------------------------------------------
def check_action(action: Any) -> int:
    """One action of the ``Discrete(4)`` action space as a Python ``int``: an integer (Python or numpy, or a 0-d
    integer array) in 0..3."""
    if action.__class__ is int and 0 <= action < N_ACTIONS:
        return action
    if not (
        isinstance(action, np.integer)
        or (isinstance(action, int) and not isinstance(action, bool))
        or (isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu")
    ):
        raise TypeError(
            f"action must be an integer of the action space Discrete({N_ACTIONS}) (0 to {N_ACTIONS - 1}), "
            f"got {action!r} ({type(action).__name__})"
        )
    value = int(action)
    if not 0 <= value < N_ACTIONS:
        raise ValueError(
            f"action {value} lies outside the action space Discrete({N_ACTIONS}): use 0 to {N_ACTIONS - 1}"
        )
    return value


def check_actions(actions: Any, num_envs: int) -> np.ndarray:
    """The actions of a batched env as an ``int64`` array ``[num_envs]``: integers in 0..3, one per sub-env (an
    ``[num_envs, 1]`` column is accepted too). One dtype, shape and range check: cheap enough per step."""
    array = np.asarray(actions)
    if array.dtype.kind not in "iu":
        raise TypeError(
            f"actions must be integers of the action space Discrete({N_ACTIONS}), one per sub-env; got dtype "
            f"{array.dtype} (floats are refused, not truncated)"
        )
    if array.shape != (num_envs,):
        if array.shape != (num_envs, 1):
            raise ValueError(f"actions must have shape ({num_envs},), one per sub-env, got shape {array.shape}")
        array = array[:, 0]
    array = array.astype(np.int64, copy=False)
    if len(array) and array.view(np.uint64).max() >= N_ACTIONS:  # negatives read as huge: one reduction
        raise ValueError(
            f"actions must lie in the action space Discrete({N_ACTIONS}) (0 to {N_ACTIONS - 1}), got {array.tolist()}"
        )
    return array


# --- text layouts and maze walls ---------------------------------------------------------------------------------
def layout_lines(rows: Any) -> list[str]:
    """The non-empty rows of a text layout: a sequence of strings, or one multi-line string."""
    if isinstance(rows, str):
        lines = [line.strip() for line in textwrap.dedent(rows).strip("\n").splitlines()]
    elif isinstance(rows, Iterable) and not isinstance(rows, (bytes, np.ndarray)):
        lines = list(rows)
        for r, line in enumerate(lines):
            if not isinstance(line, str):
                raise TypeError(f"layout rows must be strings; row {r} is {line!r} ({type(line).__name__})")
    else:
        raise TypeError(f"a layout is a list of strings or one multi-line string, got {type(rows).__name__}")
    lines = [line for line in lines if line]
    if not lines:
        raise ValueError("the layout is empty")
    size = len(lines)
    for r, line in enumerate(lines):
        if len(line) != size:
            raise ValueError(
                f"the layout must be square: row {r} has {len(line)} characters, expected {size} "
                f"(one per row of the {size} rows)"
            )
    return lines


def find_one(lines: list[str], char: str, what: str) -> tuple[int, int]:
    """The one cell of ``char`` in a layout."""
    found = [(r, c) for r, line in enumerate(lines) for c, ch in enumerate(line) if ch == char]
    if len(found) != 1:
        where = "no" if not found else f"{len(found)} ({', '.join(f'row {r} col {c}' for r, c in found)})"
        raise ValueError(f"the layout needs exactly one {what} {char!r}, found {where}")
    return found[0]


def check_cell(name: str, cell: Any, size: int) -> tuple[int, int]:
    """A ``(row, col)`` pair of integers on a ``size`` board."""
    if isinstance(cell, (str, bytes)) or not isinstance(cell, (Sequence, np.ndarray)) or len(cell) != 2:
        raise TypeError(f"{name} must be a (row, col) pair, got {cell!r}")
    row, col = (check_int(name, value) for value in cell)
    if not (0 <= row < size and 0 <= col < size):
        raise ValueError(f"{name} {(row, col)} lies outside the {size}x{size} board")
    return row, col


def check_maze_walls(walls: Any) -> np.ndarray:
    """A maze's walls as a read-only square bool array whose outer ring is all wall (so the agent, which only
    ever stands on free cells, can never leave the board)."""
    array = np.asarray(walls)
    if array.dtype.kind not in "biu":
        raise TypeError(f"walls must be a square array of bools (True = wall), got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[0] != array.shape[1]:
        raise ValueError(f"walls must be a square 2-D array, got shape {array.shape}")
    if array.dtype.kind != "b" and not np.isin(array, (0, 1)).all():
        raise ValueError("walls must hold 0 (free) and 1 (wall) only")
    array = np.array(array, dtype=bool, copy=True)
    ring = np.ones_like(array)
    ring[1:-1, 1:-1] = False
    if not array[ring].all():
        r, c = np.argwhere(ring & ~array)[0].tolist()
        raise ValueError(
            f"the maze's walls must close it: its outer ring must be all wall, but cell {(r, c)} is free "
            "(in a text layout: surround the maze with '#')"
        )
    array.flags.writeable = False
    return array


# --- board configurations ----------------------------------------------------------------------------------------
def board_config_values(config: Any) -> dict[str, Any]:
    """The fields of a ``BoardConfig``, checked for kind and range and normalised to Python values."""
    values: dict[str, Any] = {"size": check_int("size", config.size)}
    for name in ("n_goals", "n_teleporter_pairs", "min_goal_distance"):
        values[name] = check_int(name, getattr(config, name), minimum=0)
    for name in ("death_fraction", "ice_fraction", "energy_fraction"):
        values[name] = check_fraction(name, getattr(config, name))
    values["lock"] = check_flag("lock", config.lock)
    values["palette"] = check_flag("palette", config.palette)
    return values


def check_board_room(config: Any) -> None:
    """Refuse a configuration that some draw of the generator could not place (the rule: module docstring)."""
    size, lock = config.size, config.lock
    minimum = 5 if lock else 2
    if size < minimum:
        raise ValueError(f"board too small: size {size} < {minimum} (lock={lock})")
    side = config.region_side if lock else 0
    # Unit moves: the start is the first outside cell of the draw's order, so any of them; chess jumps: the
    # generator searches for a start that reaches enough goals.
    worst = config.n_goals if config.dynamics == "chess" else _fewest_goal_cells(size, side, config.min_goal_distance)
    if config.n_goals > worst:
        raise ValueError(
            f"with min_goal_distance {config.min_goal_distance}, a start can have as few as {worst} cells far "
            f"enough for the goals on a {size}x{size} board, but n_goals is {config.n_goals}; lower "
            "min_goal_distance or n_goals, or raise size"
        )
    if config.dynamics == "chess" and config.n_goals:
        jumps = _chess_jumps_short_of_goals(size, side, config.min_goal_distance, config.n_goals)
        if jumps is not None:
            raise ValueError(
                f"under chess dynamics the jumps {jumps} reach fewer than n_goals={config.n_goals} cells at "
                f"distance >= min_goal_distance={config.min_goal_distance} from any start on a {size}x{size} "
                "board; lower min_goal_distance or n_goals, or raise size"
            )
    needed = config.fixed_tiles + config.scattered_tiles
    # One path per goal and key stays free of death and ice: leave `size` cells for each.
    room = size * size - size * (config.n_goals + int(lock))
    if needed > room:
        raise ValueError(
            f"board too small for the requested tiles: a {size}x{size} board leaves room for about "
            f"{room} placed tiles once the paths to the goals are kept free, but {needed} are requested; "
            "lower the tile fractions or counts, or raise size"
        )
    if lock:
        hazards = config.count(config.death_fraction) + config.count(config.ice_fraction)
        far = _fewest_far_from_lock(size, side) - 2 - config.n_goals - 2 * config.n_teleporter_pairs
        far -= path_allowance(size, config.n_goals, config.min_goal_distance)
        if hazards > max(far, 0):
            raise ValueError(
                f"board too small for the death and ice tiles: they keep distance {LOCK_CLEARANCE} from the lock "
                f"and off the paths, which leaves about {max(far, 0)} cells on a {size}x{size} board, but "
                f"{hazards} are requested; lower death_fraction or ice_fraction, set lock=False, or raise size"
            )


def path_allowance(size: int, n_goals: int, min_goal_distance: int) -> int:
    """Cells that the paths kept free of death and ice may take far from the lock, on a board with a lock.

    An estimate (a path can be ``2 * size - 1`` cells long): ``3 * size`` for the two paths of the key (to it,
    then to the lock), nothing for the first goal (it lies behind the lock where it can, a short path), ``size``
    for each further goal, and ``2 * (min_goal_distance - 2)`` more per goal for goals drawn farther away. It
    covers, by 5 cells or more, the fewest free cells found in 20,000 draws of each configuration of a grid of
    sizes 5 to 12, 0 to 3 goals, 0 to 2 teleporter pairs and goal distances 2, 4, 6 and 9, and it leaves room
    for the paper's board (10x10, 3 goals, 25 death and ice tiles) with 1 cell to spare.
    """
    return 3 * size + size * max(n_goals - 1, 0) + 2 * n_goals * max(0, min_goal_distance - 2)


def _corner_cells(size: int, side: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """For the top-left corner (the others are its mirror images): bool masks ``(region, wall)`` over the
    flat cells, and the wall cells that can hold the lock (every one but the elbow)."""
    region = np.zeros((size, size), dtype=bool)
    wall = np.zeros((size, size), dtype=bool)
    if side:
        region[:side, :side] = True
        wall[side, : side + 1] = True
        wall[:side, side] = True
    locks = [side * size + c for c in range(side)] + [r * size + side for r in range(side)] if side else []
    return region.reshape(-1), wall.reshape(-1), locks


@lru_cache(maxsize=64)
def _fewest_goal_cells(size: int, side: int, distance: int) -> int:
    """The fewest goal candidates over the starts the generator can draw: normal cells far enough from the
    start, less one for the key where the key can take one of them."""
    region, wall, _ = _corner_cells(size, side)
    normal = ~wall
    starts = np.flatnonzero(normal & ~region)
    fewest = size * size
    for chunk in np.array_split(starts, max(1, len(starts) * size * size // 4_000_000)):
        rows, cols = np.divmod(chunk, size)
        all_rows, all_cols = np.divmod(np.arange(size * size), size)
        far = (np.abs(rows[:, None] - all_rows) + np.abs(cols[:, None] - all_cols) >= distance) & normal
        far[np.arange(len(chunk)), chunk] = False
        count = far.sum(axis=1)
        if side:  # the key: any outside cell but the start
            count -= (far & ~region).any(axis=1)
        fewest = min(fewest, int(count.min()))
    return fewest


@lru_cache(maxsize=64)
def _chess_jumps_short_of_goals(
    size: int, side: int, distance: int, n_goals: int
) -> tuple[tuple[int, int], ...] | None:
    """Under chess dynamics: a set of four of the eight jumps from which no start (with a cell for the key, as in
    :func:`_fewest_goal_cells`) reaches ``n_goals`` goal candidates with the lock shut; ``None`` if every set
    has such a start. What the start reaches is a lower bound of what the generator finds (it also reaches
    behind the lock), so a configuration that passes can always be drawn."""
    region, wall, _ = _corner_cells(size, side)
    blocked = wall.tolist()
    all_rows, all_cols = np.divmod(np.arange(size * size), size)
    starts = np.flatnonzero(~wall & ~region).tolist()
    for jumps in combinations(CHESS_JUMPS, 4):
        for start in starts:
            mask = np.zeros(size * size, dtype=bool)
            mask[_reach(size, jumps, blocked, start)] = True
            mask[start] = False
            if side and not (mask & ~region).any():
                continue  # no cell for the key: the generator tries another start
            row, col = divmod(start, size)
            goals = mask & (np.abs(all_rows - row) + np.abs(all_cols - col) >= distance)
            if int(goals.sum()) - int(bool(side) and bool((goals & ~region).any())) >= n_goals:
                break
        else:
            return jumps
    return None


def _reach(size: int, jumps: tuple[tuple[int, int], ...], blocked: list[bool], start: int) -> list[int]:
    seen = {start}
    queue = [start]
    for cell in queue:
        row, col = divmod(cell, size)
        for drow, dcol in jumps:
            r, c = row + drow, col + dcol
            if 0 <= r < size and 0 <= c < size:
                nxt = r * size + c
                if nxt not in seen and not blocked[nxt]:
                    seen.add(nxt)
                    queue.append(nxt)
    return queue


@lru_cache(maxsize=64)
def _fewest_far_from_lock(size: int, side: int) -> int:
    """Over the lock positions: the fewest non-wall cells at distance >= :data:`LOCK_CLEARANCE` from the lock."""
    _, wall, locks = _corner_cells(size, side)
    rows, cols = np.divmod(np.arange(size * size), size)
    fewest = size * size
    for lock in locks:
        r, c = divmod(lock, size)
        far = (np.abs(rows - r) + np.abs(cols - c) >= LOCK_CLEARANCE) & ~wall
        fewest = min(fewest, int(far.sum()))
    return fewest
