"""Test helpers: an exhaustive reachability check under the real rules, and scripted agents."""

from __future__ import annotations

from collections import deque

from krazy_gym import KrazyTask, Tile
from krazy_gym.core.dynamics import compile_task, step_one


def reachable_states(task: KrazyTask) -> tuple[set[int], set[int]]:
    """Breadth-first search over (cell, has_key, board) states with the env's own transition, energy ignored.

    :return: ``(cells reached, goal cells collected)`` as board cell indices (row-major)
    """
    layout = compile_task(task)
    geo = layout.geometry
    partner = layout.partner.tolist()
    start_board = tuple(layout.board.tolist())
    start = (layout.start, False, start_board)
    seen = {start}
    queue = deque([start])
    cells, goals = {layout.start}, set()
    while queue:
        pos, has_key, board = queue.popleft()
        for offset in layout.offsets.tolist():
            new_board = list(board)
            new_pos, new_key, _, reward, died, _, _ = step_one(new_board, partner, offset, pos, has_key, 99, 0)
            if died:
                continue
            if reward:
                goals.add(new_pos)
            # Only the key matters for movement; consumed goals and energy behave as normal tiles.
            frozen = tuple(new_board) if new_key != has_key else board
            state = (new_pos, new_key, frozen)
            if state not in seen:
                seen.add(state)
                queue.append(state)
                cells.add(new_pos)
    to_cell = geo.padded_to_cell
    return {int(to_cell[c]) for c in cells}, {int(to_cell[c]) for c in goals}


def check_valid(task: KrazyTask) -> None:
    board = task.board
    assert board[task.start] == Tile.NORMAL
    cells, goals = reachable_states(task)
    size = task.size
    goal_cells = {r * size + c for r, c in zip(*(board == Tile.GOAL).nonzero(), strict=True)}
    key_cells = {r * size + c for r, c in zip(*(board == Tile.KEY).nonzero(), strict=True)}
    assert goal_cells <= goals, f"unreachable goals {goal_cells - goals} in\n" + "\n".join(task.to_ascii())
    assert key_cells <= cells, "unreachable key in\n" + "\n".join(task.to_ascii())
