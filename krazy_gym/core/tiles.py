"""Tile codes, their lookup tables, the layout characters and the true colours used for rendering."""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Tile(IntEnum):
    """The nine tile codes of Krazy World (the paper's eight tile types plus the key its lock needs)."""

    NORMAL = 0
    WALL = 1
    GOAL = 2
    ICE = 3
    DEATH = 4
    LOCK = 5
    KEY = 6
    TELEPORTER = 7
    ENERGY = 8


N_TILES = len(Tile)

#: Layout character of each tile code, in code order (``A`` marks the start, a normal tile).
TILE_CHARS = ".#G~XLKTE"
CHAR_TO_TILE = {char: Tile(code) for code, char in enumerate(TILE_CHARS)}
START_CHAR = "A"

#: Tiles that turn normal once entered (consumed).
CONSUMABLE = np.zeros(N_TILES, dtype=bool)
CONSUMABLE[[Tile.GOAL, Tile.KEY, Tile.ENERGY]] = True

#: Colours (RGB) of the true tile types, for people; image observations use the palette-permuted ones.
TILE_COLORS = np.array(
    [
        (235, 235, 235),  # normal: light grey
        (40, 40, 40),  # wall: near black
        (255, 200, 0),  # goal: gold
        (120, 200, 255),  # ice: light blue
        (200, 30, 30),  # death: red
        (140, 80, 30),  # lock: brown
        (230, 120, 255),  # key: pink
        (120, 40, 200),  # teleporter: purple
        (60, 200, 60),  # energy: green
    ],
    dtype=np.uint8,
)
AGENT_COLOR = np.array((0, 90, 255), dtype=np.uint8)

#: The four moves of the identity dynamics: 0 up, 1 down, 2 left, 3 right, as (drow, dcol).
IDENTITY_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))
#: The eight two-step jumps from which ``chess`` dynamics draws four distinct ones.
CHESS_JUMPS = ((-2, 0), (2, 0), (0, -2), (0, 2), (-1, -1), (-1, 1), (1, -1), (1, 1))
