"""Observation encoders (batched): ``local`` and ``global`` one-hot vectors and ``image`` boards.

All of them read ``codes``, the palette-permuted padded board (``palette[board]``, padding shown as a wall),
so that a palette permutation changes what the agent sees and nothing else.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from krazy_gym.core.dynamics import Geometry, geometry, row_starts
from krazy_gym.core.tiles import AGENT_COLOR, N_TILES, TILE_COLORS

WINDOW_CELLS = 9
MIN_IMAGE_SIZE = 36  # SB3's CnnPolicy (NatureCNN) needs at least 36x36 pixels
WINDOW_BASE = np.arange(WINDOW_CELLS) * N_TILES


def local_obs_dim(size: int) -> int:
    return WINDOW_CELLS * N_TILES + size * size + 2


def global_obs_dim(size: int) -> int:
    return size * size * N_TILES + size * size + 2


def image_tile_pixels(size: int) -> int:
    return math.ceil(MIN_IMAGE_SIZE / size)


_ONE_HOT_OFFSETS: dict[tuple[int, int], np.ndarray] = {}


def _one_hot_offsets(n: int, dim: int, width: int) -> np.ndarray:
    """Flat offsets of each row's ``width`` one-hot groups of :data:`N_TILES` in an ``[n, dim]`` array
    (a view of one array per ``(dim, width)``, grown as needed)."""
    offsets = _ONE_HOT_OFFSETS.get((dim, width))
    if offsets is None or len(offsets) < n:
        offsets = row_starts(max(n, 1024), dim)[:, None] + np.arange(width) * N_TILES
        offsets.flags.writeable = False
        _ONE_HOT_OFFSETS[dim, width] = offsets
    return offsets[:n]


def _position_key_energy(
    out: np.ndarray,
    start: int,
    pos: np.ndarray,
    has_key: np.ndarray,
    energy: np.ndarray,
    budget: int,
    geo: Geometry,
) -> np.ndarray:
    flat = out.reshape(-1)
    flat[row_starts(len(pos), out.shape[1]) + _cell_entries(geo.size, start).take(pos)] = 1.0
    out[:, -2] = has_key
    level = out[:, -1]
    np.multiply(energy, 1.0 / budget, out=level, casting="unsafe")  # computed in float64, stored as float32
    np.minimum(level, 1.0, out=level)
    return out


@cache
def _cell_entries(size: int, start: int) -> np.ndarray:
    """``start`` + the board cell of every padded index: where an observation row one-hot encodes the cell."""
    entries = geometry(size).padded_to_cell + start
    entries.flags.writeable = False
    return entries


_WINDOW_OFFSETS: dict[int, np.ndarray] = {}


def _window_offsets(n: int, dim: int) -> np.ndarray:
    """``[WINDOW_CELLS, n]``: flat offset of window cell ``k``'s one-hot group in row ``i`` of an ``[n, dim]``
    array, window cells first so that every operation on it runs along the batch (a view of one array per
    ``dim``, grown as needed)."""
    offsets = _WINDOW_OFFSETS.get(dim)
    if offsets is None or offsets.shape[1] < n:
        offsets = np.arange(WINDOW_CELLS)[:, None] * N_TILES + row_starts(max(n, 1024), dim)
        offsets.flags.writeable = False
        _WINDOW_OFFSETS[dim] = offsets
    return offsets[:, :n]


def encode_local(
    codes: np.ndarray, pos: np.ndarray, has_key: np.ndarray, energy: np.ndarray, budget: int, geo: Geometry
) -> np.ndarray:
    """``[n, local_obs_dim]``: one-hot of the 3x3 window (row, col, code), the agent's cell, key bit, energy."""
    n = len(pos)
    dim = local_obs_dim(geo.size)
    out = np.zeros((n, dim), dtype=np.float32)
    window = codes.reshape(-1).take(geo.window[:, None] + (row_starts(n, codes.shape[1]) + pos))
    out.reshape(-1)[_window_offsets(n, dim) + window] = 1.0
    return _position_key_energy(out, WINDOW_CELLS * N_TILES, pos, has_key, energy, budget, geo)


def encode_local_one(codes: np.ndarray, pos: int, has_key: bool, energy: int, budget: int, geo: Geometry) -> np.ndarray:
    """:func:`encode_local` for one env (``codes`` ``[width**2]``), without the batch overhead."""
    out = np.zeros(local_obs_dim(geo.size), dtype=np.float32)
    out[WINDOW_BASE + codes[pos + geo.window]] = 1.0
    out[WINDOW_CELLS * N_TILES + geo.padded_to_cell[pos]] = 1.0
    out[-2] = has_key
    out[-1] = min(energy / budget, 1.0)
    return out


def encode_global(
    codes: np.ndarray, pos: np.ndarray, has_key: np.ndarray, energy: np.ndarray, budget: int, geo: Geometry
) -> np.ndarray:
    """``[n, global_obs_dim]``: one-hot of the whole board (row, col, code), then as :func:`encode_local`."""
    n = len(pos)
    cells = geo.size * geo.size
    out = np.zeros((n, global_obs_dim(geo.size)), dtype=np.float32)
    board = codes[:, geo.cell_to_padded]
    out.reshape(-1)[_one_hot_offsets(n, out.shape[1], cells) + board] = 1.0
    return _position_key_energy(out, cells * N_TILES, pos, has_key, energy, budget, geo)


def paint(board_codes: np.ndarray, agent_cells: np.ndarray, tile_px: int) -> np.ndarray:
    """``[n, H, W, 3]`` uint8 pictures of ``board_codes`` ``[n, size, size]`` in :data:`TILE_COLORS`.

    The agent's tile gets an :data:`AGENT_COLOR` square inside a one-pixel margin of its tile colour.
    """
    n, size, _ = board_codes.shape
    pictures = TILE_COLORS[board_codes]
    pictures = np.repeat(np.repeat(pictures, tile_px, axis=1), tile_px, axis=2)
    margin = 1 if tile_px >= 3 else 0
    inner = np.arange(margin, tile_px - margin)
    rows, cols = np.divmod(agent_cells, size)
    pixel_rows = (rows * tile_px)[:, None, None] + inner[None, :, None]
    pixel_cols = (cols * tile_px)[:, None, None] + inner[None, None, :]
    pictures[np.arange(n)[:, None, None], pixel_rows, pixel_cols] = AGENT_COLOR
    return pictures


def encode_image(codes: np.ndarray, pos: np.ndarray, geo: Geometry) -> np.ndarray:
    """``[n, H, W, 3]`` uint8: the board in palette colours (tile ``t`` drawn in the colour of ``P[t]``)."""
    board = codes[:, geo.cell_to_padded].reshape(-1, geo.size, geo.size)
    return paint(board, geo.padded_to_cell[pos], image_tile_pixels(geo.size))
