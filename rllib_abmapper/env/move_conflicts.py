"""Conflict tests shared by agents and dynamic obstacles: vertex conflicts and diagonal crossings.

Swaps need no test of their own: a unit may never enter a cell that was occupied at the previous
step, so two units can never trade cells.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.grid_map import GridMap


def crossing_keys(src: np.ndarray, dst: np.ndarray, grid_map: GridMap) -> np.ndarray:
    """Keys that identify a diagonal move by the 2x2 block it cuts and the diagonal it takes.

    Two diagonal moves cross (pass through each other at the block's centre) exactly when their
    keys differ only in the last bit: same block, opposite diagonals.

    Args:
        src: `(K,)` flat cells the units leave.
        dst: `(K,)` flat cells they enter.
        grid_map: the map, to split flat indices into rows and columns.

    Returns:
        `(K,)` int64, `block * 2 + (main diagonal)` for diagonal moves and -1 for the others.
    """
    rows, cols = grid_map.cell_rows, grid_map.cell_cols
    src_r, src_c, dst_r, dst_c = rows[src], cols[src], rows[dst], cols[dst]
    dr, dc = dst_r - src_r, dst_c - src_c
    diagonal = (dr != 0) & (dc != 0)
    block = np.minimum(src_r, dst_r) * grid_map.width + np.minimum(src_c, dst_c)
    return np.where(diagonal, block * 2 + (dr == dc), -1)


def move_keys(neighbours: np.ndarray, grid_map: GridMap) -> np.ndarray:
    """`(H*W, A)` the `crossing_keys` of every move of a `GridMap.neighbours` table, -1 if blocked.

    A lookup `move_keys[cell, action]` is what `crossing_keys(cell, neighbours[cell, action])`
    computes, in one gather instead of a dozen array operations (the step pays it every step).
    """
    src = np.broadcast_to(np.arange(neighbours.shape[0])[:, None], neighbours.shape)
    return crossing_keys(src, np.where(neighbours >= 0, neighbours, src), grid_map)


def step_key_tables(width: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Lookups of `crossing_keys` by the flat step `d = dst - src` of a move to a neighbour cell.

    The key of a move is `scale[d] * min(src, dst) + offset[d]`: the 2x2 block of a diagonal is
    `min(src, dst)` on the main diagonal and one cell left of it on the other, and straight moves
    and stays get `0 * min - 1 = -1`. Six array operations instead of a dozen, for units that
    only know their target cell (the dynamic obstacles).

    Args:
        width: the map's width.

    Returns:
        `(scale, offset)`, each `(2 * width + 3,)` int64, indexed by `d` (a negative `d` wraps
        around); None for `width < 3`, where a diagonal and a straight step can share a `d`.
    """
    if width < 3:
        return None
    size = 2 * width + 3
    scale = np.zeros(size, dtype=np.int64)
    offset = np.full(size, -1, dtype=np.int64)
    for step, off in ((width + 1, 1), (-width - 1, 1), (width - 1, -2), (1 - width, -2)):
        scale[step], offset[step] = 2, off
    return scale, offset


def crossed(keys: np.ndarray, other_keys: np.ndarray, num_cells: int) -> np.ndarray:
    """`(K,)` bool: which of `keys` are crossed by a move in `other_keys` (-1 entries ignored)."""
    # Two spare slots instead of masking the -1 entries: a -1 in `other_keys` marks the last one,
    # and a -1 in `keys` reads `-1 ^ 1 = -2`, the one before it, which nothing marks.
    hits = np.zeros(2 * num_cells + 2, dtype=bool)
    hits[other_keys] = True
    return hits[keys ^ 1]


def contested(targets: np.ndarray, num_cells: int) -> np.ndarray:
    """`(K,)` bool: which targets are shared with at least one other entry of `targets`."""
    counts = np.bincount(targets, minlength=num_cells)
    return counts[targets] > 1


def settle_by_priority(
    src: np.ndarray,
    dst: np.ndarray,
    moving: np.ndarray,
    priority: np.ndarray,
    grid_map: GridMap,
) -> np.ndarray:
    """Which moves go ahead when contenders for a cell, or crossing diagonals, give way.

    Of the moving units that enter the same cell, only the one with the highest priority keeps
    moving; of two diagonals that cross, only the higher one does. This is the one-step
    reservation of prioritised planners: the losers stay instead of all failing.

    Args:
        src: `(K,)` flat cells the units are on.
        dst: `(K,)` flat cells they want to enter; read only where `moving` (so -1 for blocked
            or staying units is fine).
        moving: `(K,)` bool, the units that want to move.
        priority: `(K,)` float, distinct almost surely (e.g. uniform draws).
        grid_map: the map.

    Returns:
        `(K,)` bool: `moving` with the yielding units cleared.
    """
    dst = np.where(moving, dst, src)
    prio = np.where(moving, priority, -np.inf)
    best = np.full(grid_map.num_cells, -np.inf)
    np.maximum.at(best, dst, prio)
    moving = moving & (prio == best[dst])
    keys = np.where(moving, crossing_keys(src, dst, grid_map), -1)
    lose = crossed(keys, keys, grid_map.num_cells)
    if lose.any():
        block = np.where(lose, keys >> 1, 0)
        block_best = np.full(grid_map.num_cells, -np.inf)
        np.maximum.at(block_best, block, np.where(lose, prio, -np.inf))
        moving &= ~lose | (prio == block_best[block])
    return moving


def yield_moves(
    cells: np.ndarray,
    actions: np.ndarray,
    neighbours: np.ndarray,
    priority: np.ndarray,
    grid_map: GridMap,
    acting: np.ndarray | None = None,
) -> np.ndarray:
    """The one-step yield rule: `actions` with the units that give way set to stay (0).

    Units that want to move (non-zero action onto a free cell) and whose moves conflict with each
    other (same target cell, crossing diagonals) settle it by `priority` (`settle_by_priority`);
    the losers stay. Moves onto static obstacles are left alone: they fail by the step rules.
    The environment (`agent_conflicts="yield"`), LRA* and a yielding checkpoint policy all apply
    this rule, so they yield alike.

    Args:
        cells: `(K,)` flat cells the units are on.
        actions: `(K,)` int actions (column indices of `neighbours`; 0 is staying).
        neighbours: `(H*W, A)` table of `GridMap.neighbours` (-1 for a blocked move).
        priority: `(K,)` float, distinct almost surely (e.g. uniform draws).
        grid_map: the map.
        acting: optional `(K,)` bool, the units whose moves count (finished agents' do not);
            the actions of the others are returned unchanged.

    Returns:
        `(K,)` actions, of the dtype of `actions`.
    """
    target = neighbours[cells, actions]
    wants = (actions != 0) & (target >= 0)
    if acting is not None:
        wants &= acting
    go = settle_by_priority(cells, target, wants, priority, grid_map)
    return np.where(wants & ~go, 0, actions)
