"""Krazy World transitions on padded flat boards: one scalar step and a batched step with equal semantics.

Boards are stored row-major with :data:`~krazy_gym.core.task.PAD` cells of wall around them, so that a move
is an offset of the flat index and never needs a bounds check (off the board is a wall). The scalar version
walks the move (and any ice slide) tile by tile and serves the single Gymnasium env, where numpy's per-call
overhead would dominate; the batched version serves the vector env and looks every move up in a table that
:attr:`Layout.moves` resolves once per task. Tests check that both agree step for step.

Order of effects in one step (krazy_world.md): the action costs 1 energy; the agent moves unless the move is
blocked (a wall, the border, a lock without the key); on ice it repeats the same move for free until it stands
on a non-ice tile or the next move is blocked; the tile it ends on takes effect (goal +1 and consumed, key
picked up, energy +``energy_replenish``, death, teleport to the partner); the episode terminates on death or
when the energy is 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property
from typing import NamedTuple

import numpy as np

from krazy_gym.core.task import PAD, KrazyTask
from krazy_gym.core.tiles import N_TILES, Tile

NORMAL, WALL, GOAL, ICE, DEATH, LOCK, KEY, TELEPORTER, ENERGY = (int(tile) for tile in Tile)
NO_TILE = -1  # "final" tile of a step whose move was blocked
TILE_BIT = np.left_shift(1, np.arange(N_TILES, dtype=np.int64))
#: Indexed by final tile + 1 (so that NO_TILE reads entry 0): does the step consume the tile it ends on?
CONSUMED = np.zeros(N_TILES + 1, dtype=bool)
CONSUMED[[GOAL + 1, KEY + 1, ENERGY + 1]] = True


_ROW_STARTS: dict[int, np.ndarray] = {}


def row_starts(n: int, stride: int) -> np.ndarray:
    """``[0, stride, 2 * stride, ...]`` (``n`` entries): where each env's row starts in a flattened batch.

    A read-only view of one array per stride, grown as needed (batches of every size share it).
    """
    starts = _ROW_STARTS.get(stride)
    if starts is None or len(starts) < n:
        starts = np.arange(max(n, 1024), dtype=np.int64) * stride
        starts.flags.writeable = False
        _ROW_STARTS[stride] = starts
    return starts[:n]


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

    @cached_property
    def moves(self) -> tuple[np.ndarray, np.ndarray]:
        """Every move resolved in advance, ice slides included: ``(landing, entered)``, each ``[2, width**2, 4]``
        over (has key, cell, button). ``landing`` is where the move ends before any tile effect (the cell itself
        if blocked); ``entered`` is how many tiles it entered (0 if blocked; all but the last are ice).

        Exact because what decides a move never changes during an episode: walls, locks and ice are never
        consumed, and the key only switches between the two halves of the table.
        """
        cells = self.board.size
        interior = self.geometry.cell_to_padded
        # Both halves at once: flat index key * cells + cell into the stacked [without key, with key] boards.
        blocking = np.stack([(self.board == WALL) | (self.board == LOCK), self.board == WALL]).reshape(-1)
        ice = np.tile(self.board == ICE, 2)
        half = (np.arange(2) * cells)[:, None, None]
        here = np.broadcast_to(half + interior[None, :, None], (2, len(interior), 4)).copy()
        count = np.zeros(here.shape, dtype=np.int8)
        active = np.ones(here.shape, dtype=bool)
        while active.any():
            target = here + self.offsets
            go = active & ~blocking.take(target)
            here = np.where(go, target, here)
            count += go
            active = go & ice.take(here)
        landing = np.repeat(np.arange(cells)[None, :, None], 4, axis=2).repeat(2, axis=0)
        entered = np.zeros((2, cells, 4), dtype=np.int8)
        landing[:, interior] = here - half
        entered[:, interior] = count
        return landing, entered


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
    landing: np.ndarray,
    entered_count: np.ndarray,
    pos: np.ndarray,
    has_key: np.ndarray,
    energy: np.ndarray,
    actions: np.ndarray,
    energy_replenish: int,
    entered: list[list[int]] | None = None,
) -> BatchStep:
    """One step of ``n`` envs at once; ``board``, ``pos``, ``has_key`` and ``energy`` are updated in place.

    :param board: int8 ``[n, width**2]``; :param partner: ``[n, width**2]``
    :param landing: ``[n, 2 * width**2 * 4]``, each env's :attr:`Layout.moves` ``landing`` table, flattened
        (likewise ``entered_count``): the moves, ice slides included, resolved in advance
    :param entered: if given, a list of ``n`` lists that receive the tiles entered during the step, in order
    """
    n, cells = board.shape
    flat_board, base = board.reshape(-1), row_starts(n, cells)
    move = row_starts(n, 8 * cells) + (has_key * cells + pos) * 4 + actions
    target = landing.reshape(-1).take(move)
    count = entered_count.reshape(-1).take(move)
    energy -= 1
    moved = count > 0
    here = base + target
    tile = flat_board.take(here)
    final = np.where(moved, tile, np.int8(NO_TILE))
    visited = np.where(moved, TILE_BIT.take(tile), 0) | np.where(count > 1, TILE_BIT[ICE], 0)
    if entered is not None:
        for index in np.flatnonzero(moved).tolist():
            entered[index].extend([ICE] * (int(count[index]) - 1) + [int(tile[index])])

    reward = (final == GOAL).astype(np.float32)
    got_key = final == KEY
    has_key |= got_key
    got_energy = final == ENERGY
    energy[got_energy] += energy_replenish
    consumed = np.flatnonzero(CONSUMED.take(final + 1))
    flat_board[here.take(consumed)] = NORMAL
    pos[:] = target
    teleported = np.flatnonzero(final == TELEPORTER)
    pos[teleported] = partner.reshape(-1).take(here.take(teleported))
    return BatchStep(reward, final == DEATH, final, visited, consumed)


#: Number of set bits of every tile-type bit mask (bit t = tile type t).
POPCOUNT = np.array([bin(bits).count("1") for bits in range(1 << N_TILES)], dtype=np.int64)


def visited_fraction(visited: np.ndarray | int, present: np.ndarray | int) -> np.ndarray:
    """Fraction of the tile types ``present`` (bit masks) that ``visited`` covers."""
    return POPCOUNT[np.bitwise_and(visited, present)] / POPCOUNT[present]
