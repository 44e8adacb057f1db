"""Shortest-path distance fields to goal cells, computed once per goal and cached.

Every unit in the world (agents and dynamic obstacles) walks toward a goal on the static map. A
goal's distance field, the number of moves from every cell to it, answers every planning question
by lookup: the next cell on a shortest path, how far an agent still is, whether a goal is reachable.
One breadth-first search per goal (`scipy.sparse.csgraph`) replaces an A* per unit per step.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csgraph

from rllib_abmapper.env.grid_map import GridMap, action_deltas

#: Distance stored for cells that cannot reach the goal (and for obstacle cells).
UNREACHABLE = np.int32(1 << 24)

# Rows computed per batch when building next-cell tables: bounds the (rows, H*W, A) temporaries.
_CHUNK = 32


class DistanceOracle:
    """Cached distance and next-cell tables for one map and one connectivity.

    Args:
        grid_map: the static map.
        connectivity: 4 or 8; diagonal moves cost one step like straight ones.
        max_cache_bytes: memory bound of the cache (the tables of every free cell fit for maps up
            to about 100 x 100; beyond, rows not in use are forgotten when the cache is full).

    For each cached goal cell `g`, in row `s = slots([g])[0]`: `dist[s, c]` is the number of moves
    from cell `c` to `g` (`UNREACHABLE` if none), and `next[s, c]` the cell a unit at `c` steps to
    on a shortest path (`c` itself at the goal and where `g` is unreachable). Among equally short
    continuations `next` takes the one closest to the goal in straight-line distance, so paths look
    straight rather than staircase-shaped; ties beyond that go to the lower action index.
    Storing rows in two preallocated matrices lets every unit look up its own row with one
    fancy index, `dist[slots, cells]`, with no per-episode copying.
    """

    def __init__(self, grid_map: GridMap, connectivity: int, max_cache_bytes: int = 512 << 20):
        self.grid_map = grid_map
        self.connectivity = connectivity
        self._graph = grid_map.move_graph(connectivity)
        self._neighbours = grid_map.neighbours(connectivity)
        # Padded neighbour table: -1 (off-map/static) points at an extra UNREACHABLE column.
        self._nbr_padded = np.where(self._neighbours >= 0, self._neighbours, grid_map.num_cells)
        rows, cols = np.divmod(np.arange(grid_map.num_cells), grid_map.width)
        deltas = action_deltas(connectivity)
        self._nbr_rows = rows[:, None] + deltas[None, :, 0]
        self._nbr_cols = cols[:, None] + deltas[None, :, 1]
        n = grid_map.num_cells
        capacity = min(grid_map.free_cells.size, max(64, max_cache_bytes // (8 * n)))
        # np.empty reserves address space only; rows are touched as goals are first used.
        self.dist = np.empty((capacity, n), dtype=np.int32)
        self.next = np.empty((capacity, n), dtype=np.int32)
        self._slot_of = np.full(n, -1, dtype=np.int64)
        self._goal_of = np.full(capacity, -1, dtype=np.int64)
        self._used = 0

    def __len__(self) -> int:
        return self._used

    def slots(self, goals: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
        """Rows of `dist`/`next` holding each goal's tables, computing the missing ones.

        Args:
            goals: `(K,)` flat goal cells (free cells of the map).
            keep: other goals whose rows are still in use; only needed on maps too large for the
                cache to hold every free cell, where rows of other goals may be recycled.

        Returns:
            `(K,)` int64 row indices.
        """
        goals = np.asarray(goals, dtype=np.int64).ravel()
        missing = np.unique(goals[self._slot_of[goals] < 0])
        if missing.size:
            if self._used + missing.size > len(self._goal_of):
                self._evict(np.concatenate([goals, np.asarray(keep if keep is not None else [])]))
            for start in range(0, missing.size, _CHUNK):
                self._compute(missing[start : start + _CHUNK])
        return self._slot_of[goals]

    def distance(self, goal: int) -> np.ndarray:
        """The `(H*W,)` distance row of one goal."""
        return self.dist[self.slots(np.asarray([goal]))[0]]

    def _evict(self, live: np.ndarray) -> None:
        """Forgets every row whose goal is not in `live`, compacting the rest to the front."""
        live = np.unique(live.astype(np.int64))
        kept = self._slot_of[live]
        kept = kept[kept >= 0]
        if kept.size + (len(self._goal_of) - self._used) > len(self._goal_of):
            raise MemoryError("distance cache too small for the goals in use")
        goals = self._goal_of[kept]
        self.dist[: kept.size] = self.dist[kept]
        self.next[: kept.size] = self.next[kept]
        self._slot_of[:] = -1
        self._goal_of[:] = -1
        self._slot_of[goals] = np.arange(kept.size)
        self._goal_of[: kept.size] = goals
        self._used = kept.size

    def _compute(self, goals: np.ndarray) -> None:
        raw = csgraph.shortest_path(self._graph, method="D", unweighted=True, indices=goals)
        dist = np.where(np.isfinite(raw), raw, UNREACHABLE).astype(np.int32)
        rows = np.arange(self._used, self._used + goals.size)
        self.dist[rows] = dist
        self.next[rows] = self._next_cells(dist, goals)
        self._slot_of[goals] = rows
        self._goal_of[rows] = goals
        self._used += goals.size
    def _next_cells(self, dist: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """`(K, H*W)` next cell per goal row: the neighbour with the smallest (distance, euclid)."""
        k, n = dist.shape
        padded = np.concatenate([dist, np.full((k, 1), UNREACHABLE, np.int32)], axis=1)
        nbr_dist = padded[:, self._nbr_padded].astype(np.int64)  # (K, H*W, A)
        goal_r, goal_c = np.divmod(goals, self.grid_map.width)
        euclid = (self._nbr_rows[None] - goal_r[:, None, None]) ** 2 + (
            self._nbr_cols[None] - goal_c[:, None, None]
        ) ** 2
        scale = self.grid_map.height**2 + self.grid_map.width**2 + 1
        best = np.argmin(nbr_dist * scale + euclid, axis=2)  # (K, H*W)
        nxt = np.take_along_axis(
            np.broadcast_to(self._neighbours, (k, n, self._neighbours.shape[1])),
            best[..., None],
            axis=2,
        )[..., 0]
        here = np.arange(n)
        # Obstacle cells and cells cut off from the goal stay where they are.
        return np.where((nxt >= 0) & (dist < UNREACHABLE), nxt, here).astype(np.int32)
