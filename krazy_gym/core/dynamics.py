"""Krazy World transitions on padded flat boards: one scalar step and a batched step with equal semantics.

Boards are stored row-major with :data:`~krazy_gym.core.task.PAD` cells of wall around them, so that a move
is an offset of the flat index and never needs a bounds check (off the board is a wall). The scalar version
walks the move (and any ice slide) tile by tile and serves the single Gymnasium env, where numpy's per-call
overhead would dominate; the batched version serves the vector env: one lookup per env for the move, one
gather per effect table (indexed by how the move ended), and for the envs that stepped onto ice one more
gather that crosses the run of ice ahead (:func:`ice_runs`, a per-task table: ice is never consumed). Loading a
task is therefore a few array copies, and :func:`compile_tasks` compiles many tasks per numpy call. Tests check
that both steps agree step for step.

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
    row_col: tuple[tuple[int, int], ...]  # (row, col) of every padded index ((-1, -1) on the padding)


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
    row_col = tuple(divmod(cell, size) if cell >= 0 else (-1, -1) for cell in padded_to_cell.tolist())
    return Geometry(size, width, cell_to_padded, padded_to_cell, window, row_col)


class LayoutBatch(NamedTuple):
    """Tasks compiled for stepping, one row each (padded boards, padding = wall)."""

    boards: np.ndarray  # int8 [n, width**2]: the boards at reset
    codes: np.ndarray  # int8 [n, width**2]: palette[board], what observations show
    starts: np.ndarray  # int64 [n]: padded flat index of each start
    offsets: np.ndarray  # int64 [n, 4]: flat offset of each button's move
    partner: np.ndarray  # int64 [n, width**2]: the partner teleporter of each teleporter cell, else -1
    palettes: np.ndarray  # int8 [n, N_TILES]
    present_types: np.ndarray  # int64 [n]: bit t set when tile type t is on the board at reset (walls excluded)


def compile_tasks(boards: np.ndarray, starts: np.ndarray, palettes: np.ndarray, moves: np.ndarray) -> LayoutBatch:
    """Compile ``n`` tasks given as arrays: ``boards`` ``[n, size, size]``, ``starts`` ``[n]`` (flat cells),
    ``palettes`` ``[n, N_TILES]`` and ``moves`` ``[n, 4, 2]``. Teleporters pair in reading order."""
    n, size = boards.shape[0], boards.shape[1]
    geo = geometry(size)
    rows = np.arange(n)
    padded = np.full((n, geo.width * geo.width), WALL, dtype=np.int8)
    padded[:, geo.cell_to_padded] = boards.reshape(n, -1)
    palettes = np.asarray(palettes, dtype=np.int8)
    # palette[board] row by row, as one flat gather (take_along_axis builds its index grids per call)
    codes = palettes.reshape(-1).take(padded + row_starts(n, N_TILES)[:, None])
    partner = np.full(padded.shape, -1, dtype=np.int64)
    teleporter = padded == TELEPORTER
    counts = teleporter.sum(axis=1)
    if n and (counts == counts[0]).all():
        # each row's in reading order (a 1-D nonzero: much cheaper than a 2-D one)
        cells = (teleporter.reshape(-1).nonzero()[0] % padded.shape[1]).reshape(n, int(counts[0]))
        partner[rows[:, None], cells[:, 0::2]] = cells[:, 1::2]
        partner[rows[:, None], cells[:, 1::2]] = cells[:, 0::2]
    else:
        for row in range(n):
            found = np.flatnonzero(teleporter[row])
            partner[row, found[0::2]], partner[row, found[1::2]] = found[1::2], found[0::2]
    present = np.bitwise_or.reduce(TILE_BIT[boards.reshape(n, -1)], axis=1) & ~(1 << WALL)
    moves = np.asarray(moves, dtype=np.int64)
    return LayoutBatch(
        boards=padded,
        codes=codes,
        starts=geo.cell_to_padded[np.asarray(starts, dtype=np.int64)],
        offsets=moves[:, :, 0] * geo.width + moves[:, :, 1],
        partner=partner,
        palettes=palettes,
        present_types=present,
    )


def ice_runs(boards: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """int8 ``[n, width**2, 4]``: for every ice cell of padded ``boards`` ``[n, width**2]`` and every button (flat
    ``offsets`` ``[n, 4]``), how many ice tiles follow it in a row along the button's move (0 elsewhere).

    Ice is never consumed and always passable, so a slide from an ice cell crosses exactly these tiles and then
    tries the first non-ice cell once: :func:`step_many` slides in one gather instead of one loop per ice tile.
    """
    n, cells = boards.shape
    runs = np.zeros((n, cells, 4), dtype=np.int8)
    flat = boards.reshape(-1)
    at = (flat == ICE).nonzero()[0]  # flat indices of the ice cells (1-D nonzero: much cheaper than 2-D)
    ahead = at[:, None] + offsets.take(at // cells, axis=0)  # [ice cells, 4]: the flat tile ahead
    # Most ice runs are empty: follow only the moves whose first tile ahead is ice too, one tile per pass.
    entry = (flat.take(ahead) == ICE).reshape(-1).nonzero()[0]  # = ice cell row * 4 + button
    if len(entry):
        tile = ahead.reshape(-1).take(entry)
        move = tile - at.take(entry >> 2)
        length = np.ones(len(entry), dtype=np.int8)
        live = np.arange(len(entry))
        tile += move
        while len(live):  # every tile ahead is on the board (ice lies on it) or on its wall padding
            live = live[flat.take(tile.take(live)) == ICE]
            length[live] += 1
            tile[live] += move.take(live)
        runs.reshape(-1)[at.take(entry >> 2) * 4 + (entry & 3)] = length
    return runs


def compile_task_list(tasks: list[KrazyTask]) -> LayoutBatch:
    """:func:`compile_tasks` of task objects (all of one size)."""
    size = tasks[0].size
    return compile_tasks(
        np.stack([task.board for task in tasks]),
        np.array([task.start[0] * size + task.start[1] for task in tasks], dtype=np.int64),
        np.array([task.palette for task in tasks], dtype=np.int8),
        np.array([task.moves for task in tasks], dtype=np.int64),
    )


@dataclass(frozen=True)
class Layout:
    """One task compiled for stepping (a row of a :class:`LayoutBatch`)."""

    geometry: Geometry
    board: np.ndarray  # int8 [width**2], the board at reset, padding = wall
    start: int  # padded flat index of the start
    offsets: np.ndarray  # int64 [4], flat offset of each button's move
    partner: np.ndarray  # int64 [width**2], the partner teleporter of each teleporter cell, else -1
    palette: np.ndarray  # int8 [N_TILES]
    present_types: int  # bit t set when tile type t is on the board at reset (walls excluded)


def compile_task(task: KrazyTask) -> Layout:
    batch = compile_task_list([task])
    return Layout(
        geometry=geometry(task.size),
        board=batch.boards[0],
        start=int(batch.starts[0]),
        offsets=batch.offsets[0],
        partner=batch.partner[0],
        palette=batch.palettes[0],
        present_types=int(batch.present_types[0]),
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
    effect: np.ndarray  # int8 [n]: the row of the effect tables below (how the move ended)
    visited: np.ndarray  # int64 [n]: bit t set where tile type t was entered during the step
    consumed: np.ndarray  # indices of the envs whose tile under the agent was consumed (now normal)
    consumed_at: np.ndarray  # where those tiles lie in the flattened board array (``board.reshape(-1)``)


# Per-step effects as lookup tables indexed by an "effect row": 0 when the move was blocked, t + 1 when it
# ended on tile t, N_TILES + 1 + t when it slid over ice and then ended on tile t (not ice). One gather per
# table gives every env's effect, slides included (``visited`` then carries the ice bit too).
N_ROWS = 2 * N_TILES + 1
#: The tile each row ends on (NO_TILE when blocked).
ROW_TILE = np.concatenate([[NO_TILE], np.arange(N_TILES), np.arange(N_TILES)]).astype(np.int8)
#: Tile-type bits entered by a step of each row.
FINAL_BIT = np.concatenate([[0], TILE_BIT, TILE_BIT | TILE_BIT[ICE]])
#: Goals collected by a step of each row.
FINAL_REWARD = (ROW_TILE == GOAL).astype(np.float32)
#: Does the step consume the tile it ends on / pick up the key / die / teleport?
CONSUMED = np.isin(ROW_TILE, [GOAL, KEY, ENERGY])
GETS_KEY, DIES, TELEPORTS = ROW_TILE == KEY, ROW_TILE == DEATH, ROW_TILE == TELEPORTER
#: Indexed by tile + N_TILES * has_key (``key_row``): the row of a first move onto that tile (0 where blocked:
#: a wall; a lock without the key), and of a move on from an ice tile (ICE + 1 while still on ice).
ENTRY = np.tile(np.arange(1, N_TILES + 1, dtype=np.int8), 2)
ENTRY[[WALL, N_TILES + WALL, LOCK]] = 0
SLIDE = np.where(ENTRY == 0, 0, ENTRY + N_TILES).astype(np.int8)
SLIDE[[ICE, N_TILES + ICE]] = ICE + 1
for _table in (TILE_BIT, ROW_TILE, FINAL_BIT, FINAL_REWARD, CONSUMED, GETS_KEY, DIES, TELEPORTS, ENTRY, SLIDE):
    _table.flags.writeable = False
_ENERGY_GAIN: dict[int, np.ndarray] = {}


def _energy_gain(energy_replenish: int) -> np.ndarray:
    """Energy added by a step of each effect row, one action's cost (1) included."""
    gain = _ENERGY_GAIN.get(energy_replenish)
    if gain is None:
        gain = np.where(ROW_TILE == ENERGY, energy_replenish - 1, -1).astype(np.int64)
        gain.flags.writeable = False
        _ENERGY_GAIN[energy_replenish] = gain
    return gain


def step_many(
    board: np.ndarray,
    partner: np.ndarray,
    offsets: np.ndarray,
    pos: np.ndarray,
    has_key: np.ndarray,
    energy: np.ndarray,
    actions: np.ndarray,
    energy_replenish: int,
    runs: np.ndarray,
    entered: list[list[int]] | None = None,
    key_row: np.ndarray | None = None,
) -> BatchStep:
    """One step of ``n`` envs at once; ``board``, ``pos``, ``has_key`` and ``energy`` are updated in place.

    :param board: int8 ``[n, width**2]``; :param partner: ``[n, width**2]``; :param offsets: ``[n, 4]``, the flat
        offset of each env's buttons; :param runs: their :func:`ice_runs`
    :param entered: if given, a list of ``n`` lists that receive the tiles entered during the step, in order
    :param key_row: if given, int8 ``[n]`` equal to ``N_TILES * has_key``, kept so (updated in place) by the step
    """
    n, cells = board.shape
    flat_board, base = board.reshape(-1), row_starts(n, cells)
    step = offsets.reshape(-1).take(row_starts(n, 4) + actions)
    target = base + pos + step
    if key_row is None:
        key_row = has_key * np.int8(N_TILES)
        keep_key_row = False
    else:
        keep_key_row = True
    effect = ENTRY.take(flat_board.take(target) + key_row)
    here = np.where(effect, target, base + pos)
    on_ice = (effect == ICE + 1).nonzero()[0]
    count = (effect != 0).astype(np.int64) if entered is not None else None  # tiles entered
    if len(on_ice):  # the envs on ice cross the run of ice ahead, then try the next tile once
        at, direction = target.take(on_ice), step.take(on_ice)
        run = runs.reshape(-1).take(at * 4 + actions.take(on_ice))
        at += run * direction
        ahead = at + direction
        row = SLIDE.take(flat_board.take(ahead) + key_row.take(on_ice))  # never ice: 0 where blocked
        moved = row.astype(bool)
        here[on_ice] = np.where(moved, ahead, at)
        effect[on_ice] = np.where(moved, row, np.int8(ICE + 1))
        if count is not None:
            count[on_ice] += run + moved
    if entered is not None and count is not None:
        for index in effect.nonzero()[0].tolist():
            entered[index].extend([ICE] * (int(count[index]) - 1) + [int(ROW_TILE[effect[index]])])

    picked = GETS_KEY.take(effect).nonzero()[0]
    if len(picked):
        has_key[picked] = True
        if keep_key_row:
            key_row[picked] = N_TILES
    energy += _energy_gain(energy_replenish).take(effect)
    consumed = CONSUMED.take(effect).nonzero()[0]
    consumed_at = here.take(consumed)
    flat_board[consumed_at] = NORMAL
    np.subtract(here, base, out=pos)
    teleported = TELEPORTS.take(effect).nonzero()[0]
    if len(teleported):
        pos[teleported] = partner.reshape(-1).take(here.take(teleported))
    return BatchStep(
        FINAL_REWARD.take(effect), DIES.take(effect), effect, FINAL_BIT.take(effect), consumed, consumed_at
    )


#: Number of set bits of every tile-type bit mask (bit t = tile type t).
POPCOUNT = np.array([bin(bits).count("1") for bits in range(1 << N_TILES)], dtype=np.int64)


def visited_fraction(visited: np.ndarray | int, present: np.ndarray | int) -> np.ndarray:
    """Fraction of the tile types ``present`` (bit masks) that ``visited`` covers."""
    return POPCOUNT[np.bitwise_and(visited, present)] / POPCOUNT[present]
