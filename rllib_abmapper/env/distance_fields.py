"""Shortest-path distance fields to goal cells, computed once per goal and cached.

Every unit in the world (agents and dynamic obstacles) walks toward a goal on the static map. A
goal's distance field, the number of moves from every cell to it, answers every planning question
by lookup: the next cell on a shortest path, how far an agent still is, whether a goal is reachable.
One breadth-first search per goal (`scipy.sparse.csgraph`) replaces an A* per unit per step.
"""

from __future__ import annotations

import weakref

import numpy as np
from scipy import sparse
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
        diagonal_corners: `cut` or `forbid`: whether a diagonal may pass a static corner
            (`grid_map` module docstring); `forbid` lengthens paths around obstacle corners.
        max_cache_bytes: memory bound of the cache (the tables of every free cell fit for maps up
            to about 100 x 100; beyond, rows not in use are forgotten when the cache is full, and
            the cache grows past the bound only when the rows in use do not fit).

    For each cached goal cell `g`, in row `s = slots([g])[0]`: `dist[s, c]` is the number of moves
    from cell `c` to `g` (`UNREACHABLE` if none), and `next[s, c]` the cell a unit at `c` steps to
    on a shortest path (`c` itself at the goal and where `g` is unreachable). Among equally short
    continuations `next` takes the one closest to the goal in straight-line distance, so paths look
    straight rather than staircase-shaped; ties beyond that go to the lower action index.
    Storing rows in two preallocated matrices lets every unit look up its own row with one
    fancy index, `dist[slots, cells]`, with no per-episode copying.

    Rows in use stay where they are. On a map whose free cells' tables do not all fit, a new goal
    recycles the rows of goals nobody uses: a caller that keeps reading its rows (`slots`'
    `holder`, e.g. one world's agents or obstacles) pins them until its next call, and every
    world on the map (`shared_oracle`) sees its own goals' distances whatever the others reset
    to. A row is never moved, so slot indices stay valid while they are pinned; when the pinned
    rows fill the cache it grows (new arrays: read `dist`/`next` again after calling `slots`).
    """

    def __init__(
        self,
        grid_map: GridMap,
        connectivity: int,
        max_cache_bytes: int = 512 << 20,
        diagonal_corners: str = "cut",
    ):
        self.grid_map = grid_map
        self.connectivity = connectivity
        self.diagonal_corners = diagonal_corners
        self._neighbours = grid_map.neighbours(connectivity, diagonal_corners)
        self._graph = grid_map.move_graph(connectivity, diagonal_corners=diagonal_corners)
        # Padded neighbour table: -1 (off-map/static) points at an extra UNREACHABLE column.
        self._nbr_padded = np.where(self._neighbours >= 0, self._neighbours, grid_map.num_cells)
        rows, cols = grid_map.cell_rows, grid_map.cell_cols
        deltas = action_deltas(connectivity)
        self._rows, self._cols = rows, cols
        self._deltas = deltas.astype(np.float64)
        n = grid_map.num_cells
        capacity = min(grid_map.free_cells.size, max(64, max_cache_bytes // (8 * n)))
        # np.empty reserves address space only; rows are touched as goals are first used.
        self.dist = np.empty((capacity, n), dtype=np.int32)
        self.next = np.empty((capacity, n), dtype=np.int32)
        self._slot_of = np.full(n, -1, dtype=np.int64)
        self._goal_of = np.full(capacity, -1, dtype=np.int64)
        self._used = 0
        # Whether rows can ever be recycled (the cache holds fewer rows than free cells); only
        # then are the holders' goals recorded.
        self._recycles = not self.fits_all_goals()
        # Goals each holder still reads (`slots`' holder): pinned until its next call, or until
        # the holder is garbage collected (a world that is gone releases its rows).
        self._held: weakref.WeakKeyDictionary[object, np.ndarray] = weakref.WeakKeyDictionary()

    def __len__(self) -> int:
        return self._used

    def slots(
        self, goals: np.ndarray, keep: np.ndarray | None = None, holder: object | None = None
    ) -> np.ndarray:
        """Rows of `dist`/`next` holding each goal's tables, computing the missing ones.

        Args:
            goals: `(K,)` flat goal cells (free cells of the map).
            keep: other goals whose rows are still in use; only needed on maps too large for the
                cache to hold every free cell, where rows of other goals may be recycled.
            holder: who keeps reading these rows (an object of its own per reader, weakly
                referenced): the rows of `goals` and `keep` are pinned for it, replacing what it
                pinned before, until its next call. Rows nobody pins may be recycled by any call.

        Returns:
            `(K,)` int64 row indices.
        """
        goals = np.asarray(goals, dtype=np.int64).ravel()
        if self._recycles and holder is not None:
            held = goals if keep is None else np.concatenate([goals, np.ravel(keep)])
            self._held[holder] = held.astype(np.int64)  # a copy: callers may reuse theirs
        slots = self._slot_of[goals]
        if (slots >= 0).all():
            return slots
        missing = np.unique(goals[slots < 0])
        if missing.size:
            if self._used + missing.size > len(self._goal_of):
                live = [goals, np.asarray(keep if keep is not None else [], dtype=np.int64)]
                self._make_room(missing.size, np.concatenate(live))
            for start in range(0, missing.size, _CHUNK):
                self._compute(missing[start : start + _CHUNK])
        return self._slot_of[goals]

    def fits_all_goals(self) -> bool:
        """Whether the cache can hold the tables of every free cell at once."""
        return len(self._goal_of) >= self.grid_map.free_cells.size

    def warm(self) -> None:
        """Computes the tables of every free cell (about 0.1 s for a 60 x 65 map)."""
        if not self.fits_all_goals():
            raise MemoryError("the cache cannot hold every free cell of this map")
        self.slots(self.grid_map.free_cells)

    def distance(self, goal: int) -> np.ndarray:
        """The `(H*W,)` distance row of one goal."""
        row = self.slots(np.asarray([goal]))[0]  # first: the call may grow `dist`
        return self.dist[row]

    def tables_without(
        self, goals: np.ndarray, blocked: np.ndarray, *, open_goals: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance and next-cell tables of some goals on the map with extra cells blocked.

        Not cached: the blocked cells (finished agents, say) belong to one episode.

        Args:
            goals: `(K,)` flat goal cells.
            blocked: `(H*W,)` bool, free cells no path may enter.
            open_goals: what a blocked goal means (`distances_without`).

        Returns:
            `(dist, next)`, `(K, H*W)` int32 each, with the conventions of `dist`/`next`
            (blocked cells read `UNREACHABLE` and point at themselves).
        """
        goals = np.asarray(goals, dtype=np.int64).ravel()
        dist = self.distances_without(goals, blocked, open_goals=open_goals)
        return dist, self._next_cells(dist, goals)

    def distances_without(
        self, goals: np.ndarray, blocked: np.ndarray, *, open_goals: bool = False
    ) -> np.ndarray:
        """`(K, H*W)` int32 moves from every cell to each goal with extra cells blocked.

        Args:
            goals: `(K,)` flat goal cells.
            blocked: `(H*W,)` bool, free cells no path may enter (`UNREACHABLE` there).
            open_goals: where something stands on a goal: False, the goal is reached from
                nowhere (a finished agent's replan waits for it to clear: `AgentRoutes`); True,
                the goal's own table treats it as free, the blocked cell walling only the other
                goals' routes (a reroute around standing obstacles still heads for the goal
                they stand on: `GuidedPIBTPolicy`).
        """
        goals = np.asarray(goals, dtype=np.int64).ravel()
        walled = np.flatnonzero(blocked[goals]) if open_goals else np.empty(0, np.int64)
        graph = self.grid_map.move_graph(self.connectivity, blocked, self.diagonal_corners)
        if walled.size == 0:
            return self._distances(graph, goals)
        dist = np.empty((goals.size, self.grid_map.num_cells), dtype=np.int32)
        clear = np.flatnonzero(~blocked[goals])
        if clear.size:
            dist[clear] = self._distances(graph, goals[clear])
        for k in walled:  # rare: one graph each, only its own goal opened
            own = blocked.copy()
            own[goals[k]] = False
            graph = self.grid_map.move_graph(self.connectivity, own, self.diagonal_corners)
            dist[k] = self._distances(graph, goals[k : k + 1])[0]
        return dist

    def _make_room(self, needed: int, live: np.ndarray) -> None:
        """Frees `needed` rows: forgets every goal neither in `live` nor pinned by a holder.

        The rows kept stay where they are (holders index them). If the pinned rows leave too
        little room, the cache grows.
        """
        live = np.concatenate([live, *self._held.values()])
        kept = self._slot_of[live]
        in_use = np.zeros(len(self._goal_of), dtype=bool)
        in_use[kept[kept >= 0]] = True
        forgotten = np.flatnonzero(~in_use & (self._goal_of >= 0))
        self._slot_of[self._goal_of[forgotten]] = -1
        self._goal_of[forgotten] = -1
        self._used -= forgotten.size
        if self._used + needed > len(self._goal_of):
            self._grow(self._used + needed)

    def _grow(self, rows: int) -> None:
        """New tables of at least `rows` rows (at most one per free cell), the old rows in place."""
        old = len(self._goal_of)
        capacity = min(self.grid_map.free_cells.size, max(rows, 2 * old))
        occupied = np.flatnonzero(self._goal_of >= 0)
        for name in ("dist", "next"):
            table = np.empty((capacity, self.grid_map.num_cells), dtype=np.int32)
            table[occupied] = getattr(self, name)[occupied]
            setattr(self, name, table)
        self._goal_of = np.concatenate([self._goal_of, np.full(capacity - old, -1, np.int64)])
        self._recycles = not self.fits_all_goals()

    @staticmethod
    def _distances(graph: sparse.csr_matrix, goals: np.ndarray) -> np.ndarray:
        """`(K, H*W)` int32 moves from every cell to each goal on `graph` (`UNREACHABLE` if none)."""
        raw = csgraph.shortest_path(graph, method="D", unweighted=True, indices=goals)
        raw[np.isinf(raw)] = UNREACHABLE
        return raw.astype(np.int32)

    def _compute(self, goals: np.ndarray) -> None:
        dist = self._distances(self._graph, goals)
        rows = np.flatnonzero(self._goal_of < 0)[: goals.size]  # free rows, wherever they are
        self.dist[rows] = dist
        self.next[rows] = self._next_cells(dist, goals)
        self._slot_of[goals] = rows
        self._goal_of[rows] = goals
        self._used += goals.size

    def _next_cells(self, dist: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """`(K, H*W)` next cell per goal row: the neighbour with the smallest (distance, euclid)."""
        k, n = dist.shape
        h, w = self.grid_map.height, self.grid_map.width
        scale = 4 * (h + w) + 4  # exceeds the spread of the straight-line term below
        dtype = np.int32 if (n + 2) * scale < 2**31 else np.int64
        # Distances capped at n + 1 (longer than any path) so that keys fit the integer type.
        padded = np.full((k, n + 1), n + 1, dtype=dtype)
        np.minimum(dist, n + 1, out=padded[:, :n], casting="unsafe")
        padded *= scale
        goal_r, goal_c = np.divmod(goals, w)
        off_r = (self._rows[None] - goal_r[:, None]).astype(dtype)  # (K, H*W)
        off_c = (self._cols[None] - goal_c[:, None]).astype(dtype)
        best_key = np.full((k, n), np.iinfo(dtype).max, dtype=dtype)
        best_action = np.zeros((k, n), dtype=np.int64)
        # One pass per action over (K, H*W) arrays (numpy's argmin over a short last axis is
        # an order of magnitude slower). The key orders by distance, then by the squared
        # straight-line distance to the goal, of which only the action-dependent part
        # |c - g + d|^2 - |c - g|^2 = 2 d . (c - g) + |d|^2 is needed.
        for a, (dr, dc) in enumerate(self._deltas.tolist()):
            key = padded[:, self._nbr_padded[:, a]]
            if dr:
                key += (2 * int(dr)) * off_r
            if dc:
                key += (2 * int(dc)) * off_c
            key += int(dr * dr + dc * dc)
            better = key < best_key
            np.copyto(best_key, key, where=better)
            best_action[better] = a
        nxt = self._neighbours[np.arange(n)[None, :], best_action]
        # Obstacle cells and cells cut off from the goal stay where they are.
        return np.where((nxt >= 0) & (dist < UNREACHABLE), nxt, np.arange(n)).astype(np.int32)


_SHARED: dict[tuple, DistanceOracle] = {}
_SHARED_MAX = 8
#: Memory bound of each shared oracle's cache (`DistanceOracle.max_cache_bytes`).
SHARED_CACHE_BYTES = 512 << 20
#: The most maps `reserve_shared_oracles` keeps tables of (each crowded I map's: about 3.5 MB).
MAX_SHARED_ORACLES = 64
# Maps whose full tables take at most this much are computed in one go when first shared.
_WARM_BYTES = 256 << 20


def reserve_shared_oracles(count: int) -> None:
    """Lets the process keep the tables of `count` maps (at most `MAX_SHARED_ORACLES`).

    Episodes that draw their map from more than the default 8 (`env/episode_sampling.py`) would
    otherwise rebuild a map's tables (40-75 ms on a crowded I map, measured) at most resets.
    """
    global _SHARED_MAX
    _SHARED_MAX = max(_SHARED_MAX, min(int(count), MAX_SHARED_ORACLES))


def shared_oracle(
    grid_map: GridMap, connectivity: int, diagonal_corners: str = "cut"
) -> DistanceOracle:
    """One oracle per distinct map, connectivity and corner rule in this process, warmed when it fits.

    Worlds of the same scenario (several envs per EnvRunner, evaluation envs) share the tables
    instead of each computing and storing its own.
    """
    key = (grid_map.obstacles.shape, grid_map.obstacles.tobytes(), connectivity, diagonal_corners)
    oracle = _SHARED.get(key)
    if oracle is None:
        if len(_SHARED) >= _SHARED_MAX:
            _SHARED.pop(next(iter(_SHARED)))
        oracle = _SHARED[key] = DistanceOracle(
            grid_map, connectivity, SHARED_CACHE_BYTES, diagonal_corners=diagonal_corners
        )
        if oracle.fits_all_goals() and 8 * grid_map.free_cells.size * grid_map.num_cells <= (
            _WARM_BYTES
        ):
            oracle.warm()
    return oracle
