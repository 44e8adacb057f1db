"""The static part of a world: which cells are blocked, and the move graph over the free ones.

Coordinates are `(row, col)` with row 0 at the top; a cell's flat index is `row * width + col`.
Actions are indices into `action_deltas(connectivity)`: 0 is "stay", 1-4 the four straight moves
(up, right, down, left) and, with 8-connectivity, 5-8 the diagonals (up-right, down-right,
down-left, up-left). The 4-connected action set is therefore a prefix of the 8-connected one.

Diagonal moves and static corners (`diagonal_corners`): with `cut` (the paper's rule, the default)
a diagonal move only needs its target cell free, so it may cut the corner of a static obstacle and
even squeeze between two obstacles that touch at a corner; with `forbid` (the MovingAI convention)
it also needs both orthogonal cells it passes free of static obstacles (they are on the map
whenever the target is).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy import ndimage, sparse

# (drow, dcol) per action; see the module docstring for the order.
_DELTAS_8 = np.array(
    [[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1], [-1, 1], [1, 1], [1, -1], [-1, -1]], dtype=np.int64
)
CONNECTIVITIES = (4, 8)
# Column (0-3) of each straight delta among the straight actions 1-4.
_STRAIGHT = {(int(dr), int(dc)): i for i, (dr, dc) in enumerate(_DELTAS_8[1:5].tolist())}
#: Allowed values of `diagonal_corners` (module docstring).
DIAGONAL_CORNERS = ("cut", "forbid")


def action_deltas(connectivity: int) -> np.ndarray:
    """Returns the `(A, 2)` array of `(drow, dcol)` per action for 4- or 8-connectivity."""
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be one of {CONNECTIVITIES}, got {connectivity!r}")
    return _DELTAS_8[: 5 if connectivity == 4 else 9]


@dataclass(frozen=True, eq=False)
class GridMap:
    """A static occupancy grid.

    Attributes:
        obstacles: `(H, W)` bool array, True where a static obstacle stands.
        name: a label for logs and renders (file name, generator and seed, ...).
    """

    obstacles: np.ndarray
    name: str = "map"
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        grid = np.asarray(self.obstacles, dtype=bool)
        if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
            raise ValueError(f"map obstacles must be a non-empty 2-D array, got shape {grid.shape}")
        grid.setflags(write=False)
        object.__setattr__(self, "obstacles", grid)

    # Cached: the step reads these thousands of times per episode, and the map never changes.
    @cached_property
    def height(self) -> int:
        """Number of rows."""
        return int(self.obstacles.shape[0])

    @cached_property
    def width(self) -> int:
        """Number of columns."""
        return int(self.obstacles.shape[1])

    @cached_property
    def num_cells(self) -> int:
        """Height x width."""
        return self.height * self.width

    @cached_property
    def free_cells(self) -> np.ndarray:
        """Flat indices of the free cells, ascending."""
        return np.flatnonzero(~self.obstacles.ravel())

    @cached_property
    def cell_rows(self) -> np.ndarray:
        """`(H*W,)` row of each flat cell index (a lookup is cheaper than a division)."""
        rows = np.arange(self.num_cells) // self.width
        rows.setflags(write=False)
        return rows

    @cached_property
    def cell_cols(self) -> np.ndarray:
        """`(H*W,)` column of each flat cell index."""
        cols = np.arange(self.num_cells) % self.width
        cols.setflags(write=False)
        return cols

    @property
    def obstacle_density(self) -> float:
        """Share of cells that are static obstacles."""
        return float(self.obstacles.mean())

    def neighbours(self, connectivity: int, diagonal_corners: str = "cut") -> np.ndarray:
        """`(H*W, A)` int64 table: the cell each action leads to, or -1 if off-map or static.

        Row `c` column `a` is the flat index reached from cell `c` with action `a`; column 0
        (stay) is `c` itself for free cells. Rows of obstacle cells are all -1. With
        `diagonal_corners="forbid"` a diagonal also reads -1 where either orthogonal cell it
        passes is static (module docstring).
        """
        if diagonal_corners not in DIAGONAL_CORNERS:
            raise ValueError(
                f"diagonal_corners must be one of {DIAGONAL_CORNERS}, got {diagonal_corners!r}"
            )
        if connectivity == 4:
            diagonal_corners = "cut"  # no diagonals: one table for both rules
        key = ("neighbours", connectivity, diagonal_corners)
        if key not in self._cache:
            deltas = action_deltas(connectivity)
            rows, cols = np.divmod(np.arange(self.num_cells), self.width)
            nr = rows[:, None] + deltas[None, :, 0]
            nc = cols[:, None] + deltas[None, :, 1]
            inside = (nr >= 0) & (nr < self.height) & (nc >= 0) & (nc < self.width)
            target = np.where(inside, nr * self.width + nc, 0)
            valid = inside & ~self.obstacles.ravel()[target] & ~self.obstacles.ravel()[:, None]
            if diagonal_corners == "forbid":
                # A diagonal (dr, dc) passes the straight moves (dr, 0) and (0, dc); both are
                # among the straight columns 1-4 of the same row, so two lookups decide it.
                straight = valid[:, 1:5]
                for a in range(5, len(deltas)):
                    dr, dc = deltas[a]
                    valid[:, a] &= straight[:, _STRAIGHT[(int(dr), 0)]]
                    valid[:, a] &= straight[:, _STRAIGHT[(0, int(dc))]]
            table = np.where(valid, target, -1)
            table.setflags(write=False)
            self._cache[key] = table
        return self._cache[key]

    def derived(self, key: tuple[Any, ...], build: Callable[[], np.ndarray]) -> np.ndarray:
        """A read-only table computed from this map alone, built once and shared by its worlds.

        Worlds on one map (an `episode_sampling` run builds one per drawn team size) share its
        tables instead of each building and holding a copy: a world costs less to build and the
        worlds stepped in turn touch less memory.

        Args:
            key: names the table and every argument `build` depends on besides the map.
            build: computes the table; called on the first request for `key` only.
        """
        table = self._cache.get(key)
        if table is None:
            table = self._cache[key] = build()
            table.setflags(write=False)
        return table

    def move_graph(
        self,
        connectivity: int,
        blocked: np.ndarray | None = None,
        diagonal_corners: str = "cut",
    ) -> sparse.csr_matrix:
        """Sparse `(H*W, H*W)` adjacency of one-step moves between free cells (unit weights).

        Args:
            connectivity: 4 or 8.
            blocked: optional `(H*W,)` bool, free cells no move may enter or leave (finished
                agents, say); such graphs belong to one episode and are not cached.
            diagonal_corners: `cut` or `forbid`, as for `neighbours`.
        """
        key = ("graph", connectivity, diagonal_corners)
        if blocked is None and key in self._cache:
            return self._cache[key]
        table = self.neighbours(connectivity, diagonal_corners)[:, 1:]
        edge = table >= 0
        if blocked is not None:
            edge &= ~blocked[:, None]
            edge &= ~blocked[np.where(edge, table, 0)]
        # CSR arrays straight from the row-major table: no COO conversion or sort needed.
        indptr = np.zeros(self.num_cells + 1, dtype=np.int32)
        np.cumsum(edge.sum(axis=1), out=indptr[1:])
        indices = table[edge].astype(np.int32)
        graph = sparse.csr_matrix(
            (np.ones(indices.size), indices, indptr), shape=(self.num_cells, self.num_cells)
        )
        if blocked is None:
            self._cache[key] = graph
        return graph

    def components(self, connectivity: int, diagonal_corners: str = "cut") -> np.ndarray:
        """`(H*W,)` int64 label of each free cell's connected component; -1 on obstacles.

        With `diagonal_corners="forbid"` every diagonal move has a two-move straight detour, so
        the components are the 4-connected ones.
        """
        key = ("components", connectivity, diagonal_corners)
        if key not in self._cache:
            diagonal = connectivity == 8 and diagonal_corners == "cut"
            structure = np.ones((3, 3), bool) if diagonal else None
            labels, _ = ndimage.label(~self.obstacles, structure=structure)
            flat = labels.ravel().astype(np.int64) - 1
            flat.setflags(write=False)
            self._cache[key] = flat
        return self._cache[key]

    def corner_cells(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """How many static cells each move passes beside it: 1 cuts a corner, 2 squeezes.

        A diagonal move passes two cells, `(r0, c1)` and `(r1, c0)`; a straight move or a stay
        passes none. `diagonal_corners="forbid"` refuses every move with a count above 0.

        Args:
            src: `(K,)` flat cells units moved from.
            dst: `(K,)` flat cells they moved to (equal to `src` for a unit that stayed).

        Returns:
            `(K,)` int64 in {0, 1, 2}.
        """
        src, dst = np.asarray(src, dtype=np.int64), np.asarray(dst, dtype=np.int64)
        r0, c0 = self.cell_rows[src], self.cell_cols[src]
        r1, c1 = self.cell_rows[dst], self.cell_cols[dst]
        diagonal = (np.abs(r1 - r0) == 1) & (np.abs(c1 - c0) == 1)
        # Both cells are on the map whenever both ends are.
        flat = self.obstacles.ravel()
        beside = flat[r0 * self.width + c1].astype(np.int64) + flat[r1 * self.width + c0]
        return np.where(diagonal, beside, 0)

    def to_ascii(self) -> str:
        """The map as ASCII art: `#` static obstacle, `.` free."""
        return "\n".join("".join("#" if v else "." for v in row) for row in self.obstacles)
