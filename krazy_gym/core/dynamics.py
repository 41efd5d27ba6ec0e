"""Krazy World transitions on padded flat boards: one scalar step and a batched step with equal semantics.

Boards are stored row-major with :data:`~krazy_gym.core.task.PAD` cells of wall around them, so that a move
is an offset of the flat index and never needs a bounds check (off the board is a wall). The scalar version
serves the single Gymnasium env, where numpy's per-call overhead would dominate; the batched version serves
the vector env. Tests check that both agree step for step.

Order of effects in one step (krazy_world.md): the action costs 1 energy; the agent moves unless the move is
blocked (a wall, the border, a lock without the key); on ice it repeats the same move for free until it stands
on a non-ice tile or the next move is blocked; the tile it ends on takes effect (goal +1 and consumed, key
picked up, energy +``energy_replenish``, death, teleport to the partner); the episode terminates on death or
when the energy is 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import NamedTuple

import numpy as np

from krazy_gym.core.task import PAD, KrazyTask
from krazy_gym.core.tiles import N_TILES, Tile

NORMAL, WALL, GOAL, ICE, DEATH, LOCK, KEY, TELEPORTER, ENERGY = (int(tile) for tile in Tile)
NO_TILE = -1  # "final" tile of a step whose move was blocked
TILE_BIT = np.left_shift(1, np.arange(N_TILES, dtype=np.int64))


@cache
def row_starts(n: int, stride: int) -> np.ndarray:
    """``[0, stride, 2 * stride, ...]`` (``n`` entries): where each env's row starts in a flattened batch."""
    starts = np.arange(n, dtype=np.int64) * stride
    starts.flags.writeable = False
    return starts


@dataclass(frozen=True)
class Geometry:
    """Index maps between board cells (row-major, ``size**2``) and padded flat indices."""

    size: int
    width: int
    cell_to_padded: np.ndarray  # int64 [size**2]
    padded_to_cell: np.ndarray  # int64 [width**2], -1 on the padding
    window: np.ndarray  # int64 [9]: offsets of the 3x3 window around a cell, row-major


@cache
def geometry(size: int) -> Geometry:
    width = size + 2 * PAD
    rows, cols = np.divmod(np.arange(size * size), size)
    cell_to_padded = (rows + PAD) * width + cols + PAD
    padded_to_cell = np.full(width * width, -1, dtype=np.int64)
    padded_to_cell[cell_to_padded] = np.arange(size * size)
    window = np.array([drow * width + dcol for drow in (-1, 0, 1) for dcol in (-1, 0, 1)], dtype=np.int64)
    for array in (cell_to_padded, padded_to_cell, window):
        array.flags.writeable = False
    return Geometry(size, width, cell_to_padded, padded_to_cell, window)


@dataclass(frozen=True)
class Layout:
    """A task compiled for stepping."""

    geometry: Geometry
    board: np.ndarray  # int8 [width**2], the board at reset, padding = wall
    start: int  # padded flat index of the start
    offsets: np.ndarray  # int64 [4], flat offset of each button's move
    partner: np.ndarray  # int64 [width**2], the partner teleporter of each teleporter cell, else -1
    palette: np.ndarray  # int8 [N_TILES]
    present_types: int  # bit t set when tile type t is on the board at reset (walls excluded)


def compile_task(task: KrazyTask) -> Layout:
    geo = geometry(task.size)
    board = np.full(geo.width * geo.width, WALL, dtype=np.int8)
    board[geo.cell_to_padded] = task.board.reshape(-1)
    partner = np.full(geo.width * geo.width, -1, dtype=np.int64)
    teleporters = geo.cell_to_padded[np.flatnonzero(task.board == TELEPORTER)]
    partner[teleporters[0::2]], partner[teleporters[1::2]] = teleporters[1::2], teleporters[0::2]
    present = int(np.bitwise_or.reduce(TILE_BIT[task.board.reshape(-1)])) & ~(1 << WALL)
    return Layout(
        geometry=geo,
        board=board,
        start=int(geo.cell_to_padded[task.start[0] * task.size + task.start[1]]),
        offsets=np.array([drow * geo.width + dcol for drow, dcol in task.moves], dtype=np.int64),
        partner=partner,
        palette=np.array(task.palette, dtype=np.int8),
        present_types=present,
    )


def step_one(
    board: list[int],
    partner: list[int],
    offset: int,
    pos: int,
    has_key: bool,
    energy: int,
    energy_replenish: int,
) -> tuple[int, bool, int, int, bool, list[int], int]:
    """One step of one env, on Python lists (``board`` is modified where a tile is consumed).

    :return: ``(pos, has_key, energy, reward, died, tiles_entered, final_tile)``; ``final_tile`` is the tile the
        move ended on (:data:`NO_TILE` if blocked, ``ICE`` if the slide stopped on ice)
    """
    energy -= 1
    entered: list[int] = []
    final = NO_TILE
    target = pos + offset
    while True:
        tile = board[target]
        if tile == WALL or (tile == LOCK and not has_key):
            break
        pos = target
        entered.append(tile)
        final = tile
        if tile != ICE:
            break
        target = pos + offset
    reward = 0
    died = False
    if final == GOAL:
        reward = 1
        board[pos] = NORMAL
    elif final == KEY:
        has_key = True
        board[pos] = NORMAL
    elif final == ENERGY:
        energy += energy_replenish
        board[pos] = NORMAL
    elif final == DEATH:
        died = True
    elif final == TELEPORTER:
        pos = partner[pos]
    return pos, has_key, energy, reward, died, entered, final


class BatchStep(NamedTuple):
    reward: np.ndarray  # float32 [n]: goals collected this step
    died: np.ndarray  # bool [n]: entered a death tile
    final: np.ndarray  # int8 [n]: the tile the move ended on, NO_TILE if blocked
    visited: np.ndarray  # int64 [n]: bit t set where tile type t was entered during the step
    consumed: np.ndarray  # indices of the envs whose tile under the agent was consumed (now normal)


def step_many(
    board: np.ndarray,
    partner: np.ndarray,
    offsets: np.ndarray,
    pos: np.ndarray,
    has_key: np.ndarray,
    energy: np.ndarray,
    actions: np.ndarray,
    energy_replenish: int,
    entered: list[list[int]] | None = None,
) -> BatchStep:
    """One step of ``n`` envs at once; ``board``, ``pos``, ``has_key`` and ``energy`` are updated in place.

    :param board: int8 ``[n, width**2]``; :param partner: ``[n, width**2]``; :param offsets: ``[n, 4]``
    :param entered: if given, a list of ``n`` lists that receive the tiles entered during the step, in order
    """
    # Flat indices into the whole batch (env row * cells + cell): one `take` per lookup, no 2-D fancy indexing.
    n, cells = board.shape
    flat_board, base = board.reshape(-1), row_starts(n, cells)
    offset = offsets.reshape(-1).take(row_starts(n, 4) + actions)
    energy -= 1
    here = base + pos
    # The first move, for every env at once.
    target = here + offset
    tile = flat_board.take(target)
    moved = (tile != WALL) & ((tile != LOCK) | has_key)
    here = np.where(moved, target, here)
    final = np.where(moved, tile, NO_TILE).astype(np.int8)
    visited = np.where(moved, TILE_BIT.take(tile), 0)
    if entered is not None:
        for index in np.flatnonzero(moved).tolist():
            entered[index].append(int(tile[index]))
    # Ice slides: the same move again, for the envs standing on ice, until none is.
    active = np.flatnonzero(moved & (tile == ICE))
    while len(active):
        target = here.take(active) + offset.take(active)
        tile = flat_board.take(target)
        go = (tile != WALL) & ((tile != LOCK) | has_key.take(active))
        active, target, tile = active[go], target[go], tile[go]
        here[active] = target
        final[active] = tile
        visited[active] |= TILE_BIT.take(tile)
        if entered is not None:
            for index, code in zip(active.tolist(), tile.tolist(), strict=True):
                entered[index].append(code)
        active = active[tile == ICE]

    reward = (final == GOAL).astype(np.float32)
    got_key = final == KEY
    has_key |= got_key
    got_energy = final == ENERGY
    energy[got_energy] += energy_replenish
    consumed = np.flatnonzero((final == GOAL) | got_key | got_energy)
    flat_board[here.take(consumed)] = NORMAL
    pos[:] = here - base
    teleported = np.flatnonzero(final == TELEPORTER)
    pos[teleported] = partner.reshape(-1).take(here.take(teleported))
    return BatchStep(reward, final == DEATH, final, visited, consumed)


#: Number of set bits of every tile-type bit mask (bit t = tile type t).
POPCOUNT = np.array([bin(bits).count("1") for bits in range(1 << N_TILES)], dtype=np.int64)


def visited_fraction(visited: np.ndarray | int, present: np.ndarray | int) -> np.ndarray:
    """Fraction of the tile types ``present`` (bit masks) that ``visited`` covers."""
    return POPCOUNT[np.bitwise_and(visited, present)] / POPCOUNT[present]
