"""Egocentric observations for all agents at once.

Each agent sees a `(C, V, V)` window centred on itself, `V = 2 * radius + 1`, plus a small vector.
Cells outside the map read as static obstacles. Two encodings:

`default` (5 channels, one per kind of thing):
    0. static obstacles, off-map cells, and finished agents that still block (they never move again)
    1. other active agents: 1.0 where one stands now, fading `1 - k / (L + 1)` where one stood `k`
       steps ago (k = 1..L, L = `trail_length`, 0.75 / 0.5 / 0.25 for L = 3); the agent's own
       trail is left out
    2. dynamic obstacles, with the same fading trails
    3. the guidance path: a shortest path to the goal, the agent's own cell and the next
       `guidance_length` cells (1.0)
    4. the sub-goal, 3 cells ahead on the guidance path (or the goal when closer) (1.0)
    vector (5,): sub-goal offset `(drow / 3, dcol / 3)`, its angle `atan2(drow, dcol) / pi`,
    remaining shortest-path distance over the initial one (clipped to 2), and the share of the
    agent's step budget left (lifelong tasks: both of the current goal, from when it was given).

`reference` (3 channels, the authors' layout, SPEC section 2):
    0. static obstacles / off-map and all other agents (1.0)
    1. dynamic obstacles and other active agents with fading trails
    2. guidance path (0.5) and sub-goal (1.0)
    vector (3,): `(dx / 20, dy / 20, atan2(dy, dx))` to the sub-goal, with `x` the column and
    `y` the row offset.

With `forecast_channel` (env option `forecast_steps`, not in the paper) the `default` encoding
gains channel 5: the dynamic obstacles' forecast occupancy over the next K steps
(`env/obstacle_forecast.py`), each cell the largest `p_k * (1 - (k - 1) / K)` over steps
`k = 1..K`, so near and likely cells read high and far or unlikely ones low, as the trails fade
into the past.

With `waiting_entry` (env option `observe_waiting`, not in the paper) the vector gains one last
entry in either encoding: the steps the agent has stood on its cell, over `WAIT_SCALE` (clipped to
1). A memoryless policy cannot otherwise tell a fresh stop from a deadlock; LRA* keeps the same
count to grow its agitation.

All window gathering is one fancy-index into a sliding-window view of padded global layers; the
per-agent pieces (path, sub-goal, removing an agent's own trail) are batched scatters.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from rllib_abmapper.env.grid_map import GridMap

ENCODINGS = ("default", "reference")
#: The channels of the `default` encoding (module docstring), for code that reads observations.
DEFAULT_NUM_CHANNELS = 5
STATIC_CHANNEL = 0
AGENT_CHANNEL = 1
OBSTACLE_CHANNEL = 2
PATH_CHANNEL = 3
SUBGOAL_CHANNEL = 4
#: The optional sixth channel of the `default` encoding (`forecast_channel`).
FORECAST_CHANNEL = 5
SUBGOAL_AHEAD = 3
WAIT_SCALE = 10


class ObservationBuilder:
    """Builds `(N, C, V, V)` windows and `(N, D)` vectors from the world's arrays.

    Args:
        grid_map: the static map.
        radius: window radius `r` (`V = 2r + 1`).
        encoding: `"default"` or `"reference"` (module docstring).
        trail_length: number of past positions drawn as fading trails.
        waiting_entry: append the waiting time to the vector (module docstring).
        forecast_channel: add the obstacle forecast channel (`default` only; module docstring).
    """

    def __init__(
        self,
        grid_map: GridMap,
        radius: int,
        encoding: str,
        trail_length: int,
        waiting_entry: bool = False,
        forecast_channel: bool = False,
    ):
        if encoding not in ENCODINGS:
            raise ValueError(f"observation must be one of {ENCODINGS}, got {encoding!r}")
        if forecast_channel and encoding != "default":
            raise ValueError("the forecast channel needs the 'default' observation")
        self.grid_map = grid_map
        self.radius = radius
        self.encoding = encoding
        self.trail_length = trail_length
        self.size = 2 * radius + 1
        self.num_channels = DEFAULT_NUM_CHANNELS if encoding == "default" else 3
        self.forecast_channel = forecast_channel
        self.num_channels += int(forecast_channel)
        #: Rows of the arrays `build` returns; None: one per agent. A team env that pads its team
        #: to a fixed size sets it: rows past the agents' are padding (zero window, zero vector),
        #: written here once rather than copied onto after the build.
        self.rows: int | None = None
        self.vector_size = 5 if encoding == "default" else 3
        #: Bounds of each vector entry, for observation spaces.
        if encoding == "default":
            self.vector_low = np.array([-1, -1, -1, 0, 0], dtype=np.float32)
            self.vector_high = np.array([1, 1, 1, 2, 1], dtype=np.float32)
        else:
            self.vector_low = np.array([-1, -1, -np.pi], dtype=np.float32)
            self.vector_high = np.array([1, 1, np.pi], dtype=np.float32)
        self.waiting_entry = waiting_entry
        if waiting_entry:
            self.vector_size += 1
            self.vector_low = np.append(self.vector_low, np.float32(0))
            self.vector_high = np.append(self.vector_high, np.float32(1))
        w, r = grid_map.width, radius
        c = self.num_channels
        ref = encoding == "reference"
        if ref:  # agents and obstacles share channel 1, path and sub-goal channel 2
            self._agent_ch, self._obstacle_ch, self._path_ch, self._sub_ch = 1, 1, 2, 2
        else:
            self._agent_ch, self._obstacle_ch = AGENT_CHANNEL, OBSTACLE_CHANNEL
            self._path_ch, self._sub_ch = PATH_CHANNEL, SUBGOAL_CHANNEL
        self._path_value = 0.5 if ref else 1.0
        # (H+2r, W+2r, C) global layers; channel 0 starts as static + off-map.
        self._base = grid_map.derived(("observation_base", r, c), self._empty_layers)
        self._layers = self._base.copy()
        self._flat = self._layers.reshape(-1)
        # (H, W, C, V, V) view: the window of cell (row, col) is windows[row, col].
        self._windows = sliding_window_view(self._layers, (self.size, self.size), axis=(0, 1))
        rows, cols = grid_map.cell_rows, grid_map.cell_cols
        self._rows, self._cols = rows, cols
        # Flat index of channel 0 of each map cell in the padded layers.
        self._cell0 = grid_map.derived(
            ("observation_cell0", r, c), lambda: ((rows + r) * (w + 2 * r) + (cols + r)) * c
        )
        # Trail value per lag: index 0 = now.
        self._lag_values = (
            1.0 - np.arange(trail_length + 1, dtype=np.float32) / (trail_length + 1)
        ).astype(np.float32)
        self._owners = np.full((trail_length + 1, grid_map.num_cells), -1, dtype=np.int64)
        self._lag_idx = np.arange(trail_length + 1)[:, None]
        self._lag_column = self._lag_values[:, None, None]
        # Per count of active agents and obstacles: channel offsets and values of the trail scatter.
        self._trail_patterns: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def build(
        self,
        agent_hist: np.ndarray,
        active: np.ndarray,
        frozen_blocking: np.ndarray,
        obstacle_pos: np.ndarray,
        obstacle_trail: np.ndarray,
        path: np.ndarray,
        progress: np.ndarray,
        time_left: np.ndarray,
        waiting: np.ndarray | None = None,
        forecast: np.ndarray | None = None,
        active_only: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observations of every agent (or of the active ones, `active_only`).

        Args:
            agent_hist: `(L + 1, N)` flat cells, row 0 now, row k k steps ago.
            active: `(N,)` bool, agents still acting.
            frozen_blocking: `(N,)` bool, finished agents that stay on the grid.
            obstacle_pos: `(M,)` flat cells of the dynamic obstacles.
            obstacle_trail: `(L, M)` their past cells, row 0 the most recent.
            path: `(N, K + 1)` flat cells of each agent's guidance path, column 0 its own cell.
            progress: `(N,)` remaining over initial shortest-path distance.
            time_left: `(N,)` share of the step budget left.
            waiting: `(N,)` steps each agent has stood on its cell (read with `waiting_entry`).
            forecast: `(H*W,)` float32 forecast layer (read with `forecast_channel`).
            active_only: build the rows of active agents only; finished agents' rows are
                zeros. Every active agent's row is the same as without it (what it shows of
                the others comes from the global layers, which are built in full).

        Returns:
            `(grid, vector)`: `(N, C, V, V)` and `(N, D)` float32.
        """
        n = agent_hist.shape[1]
        r, cell0 = self.radius, self._cell0
        ref = self.encoding == "reference"
        here = agent_hist[0]
        act_hist = agent_hist[:, active]
        ids = np.flatnonzero(active)
        # Rows to build: all agents, or (active_only, some finished) the active ones.
        sel = ids if active_only and ids.size < n else None
        if sel is not None:
            path, progress, time_left = path[sel], progress[sel], time_left[sel]
            waiting = None if waiting is None else waiting[sel]
        np.copyto(self._layers, self._base)
        # Channel 0: what never moves again (and, in the reference layout, every agent).
        self._flat[cell0[here[frozen_blocking]]] = 1.0
        if ref:
            self._flat[cell0[act_hist[0]]] = 1.0
        # Fading trails: each cell keeps the value of its most recent visit (a max, since values
        # fall with age), agents and obstacles in one scatter.
        lags = self.trail_length + 1
        obstacle_hist = np.concatenate([obstacle_pos[None], obstacle_trail], axis=0)
        units = np.concatenate([act_hist, obstacle_hist], axis=1)  # (lags, Na + M)
        offsets, values = self._trail_pattern(act_hist.shape[1], obstacle_hist.shape[1])
        np.maximum.at(self._flat, (cell0[units] + offsets).ravel(), values)
        if self.forecast_channel:
            self._flat[cell0 + FORECAST_CHANNEL] = forecast

        # Path cells as map rows/cols; column 0 is each agent's own cell.
        path_rows, path_cols = self._rows[path], self._cols[path]
        rows, cols = path_rows[:, 0], path_cols[:, 0]
        if sel is None:
            grid = self._window_rows(rows, cols)  # (N, C, V, V) (`self.rows` rows), a copy
        else:
            grid = self._windows[rows, cols]  # (Na, C, V, V): the active agents' rows
        idx = np.arange(rows.size)
        # Grid rows of the active agents: their ids, or (only they are built) 0..Na-1.
        own_rows = ids if sel is None else idx
        self._remove_own_trail(grid, act_hist, ids, obstacle_hist, lags, own_rows)
        if ref:
            grid[idx, 0, r, r] = 0.0

        # Guidance path and sub-goal, as window offsets from the agent's cell.
        prow = path_rows - (rows - r)[:, None]  # (N, K + 1)
        pcol = path_cols - (cols - r)[:, None]
        ahead = min(SUBGOAL_AHEAD, path.shape[1] - 1)
        if path.shape[1] - 1 > r:  # a path longer than the radius can leave the window
            inside = (prow >= 0) & (prow < self.size) & (pcol >= 0) & (pcol < self.size)
            who = np.broadcast_to(idx[:, None], path.shape)[inside]
            grid[who, self._path_ch, prow[inside], pcol[inside]] = self._path_value
        else:
            grid[idx[:, None], self._path_ch, prow, pcol] = self._path_value
        grid[idx, self._sub_ch, prow[:, ahead], pcol[:, ahead]] = 1.0
        drow = (prow[:, ahead] - r).astype(np.float32)
        dcol = (pcol[:, ahead] - r).astype(np.float32)

        padded = np.zeros((grid.shape[0], self.vector_size), dtype=np.float32)
        vector = padded[: rows.size]  # the agents' rows; padding rows stay 0
        if ref:
            vector[:, 0] = dcol / 20.0
            vector[:, 1] = drow / 20.0
            vector[:, 2] = np.arctan2(drow, dcol)
        else:
            vector[:, 0] = drow / SUBGOAL_AHEAD
            vector[:, 1] = dcol / SUBGOAL_AHEAD
            vector[:, 2] = np.arctan2(drow, dcol) / np.pi
            vector[:, 3] = np.minimum(progress, 2.0)
            vector[:, 4] = time_left
        if self.waiting_entry:
            vector[:, -1] = np.minimum(waiting, WAIT_SCALE) / WAIT_SCALE
        if sel is None:
            return grid, padded
        return self._scatter_rows(grid, padded, sel, n)

    def _scatter_rows(
        self, grid: np.ndarray, vector: np.ndarray, sel: np.ndarray, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """`(Na, C, V, V)`, `(Na, D)` rows of agents `sel` -> `(N, ...)` arrays, zeros elsewhere.

        `N` is `self.rows` when set (padding rows are zeros too). The grid is laid out channels
        last in memory, as the window gather writes it.
        """
        total = n if self.rows is None else self.rows
        c, v = self.num_channels, self.size
        full = np.zeros((total, v, v, c), dtype=np.float32).transpose(0, 3, 1, 2)
        full[sel] = grid
        full_vector = np.zeros((total, self.vector_size), dtype=np.float32)
        full_vector[sel] = vector
        return full, full_vector

    def _empty_layers(self) -> np.ndarray:
        """`(H+2r, W+2r, C)` layers with only the static map (and the off-map border) drawn."""
        gm, r = self.grid_map, self.radius
        h, w = gm.height, gm.width
        base = np.zeros((h + 2 * r, w + 2 * r, self.num_channels), dtype=np.float32)
        base[..., 0] = 1.0
        base[r : r + h, r : r + w, 0] = gm.obstacles
        return base

    def _window_rows(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """`(N, C, V, V)` windows centred on `(N,)` cells, or `(self.rows, C, V, V)` padded."""
        n, total = rows.size, self.rows
        if total is None or total == n:
            return self._windows[rows, cols]
        # One gather into the padded array: padding rows read window (0, 0), then are cleared.
        index = np.zeros((2, total), dtype=np.int64)
        index[0, :n], index[1, :n] = rows, cols
        grid = self._windows[index[0], index[1]]
        grid[n:] = 0.0
        return grid

    def _trail_pattern(self, agents: int, obstacles: int) -> tuple[np.ndarray, np.ndarray]:
        """`(1, agents + obstacles)` channel offsets and `(lags * (agents + obstacles),)` values."""
        pattern = self._trail_patterns.get((agents, obstacles))
        if pattern is None:
            offsets = np.repeat([self._agent_ch, self._obstacle_ch], [agents, obstacles])[None]
            values = np.repeat(self._lag_values, agents + obstacles)
            pattern = self._trail_patterns[agents, obstacles] = (offsets, values)
        return pattern

    def _remove_own_trail(
        self,
        grid: np.ndarray,
        hist: np.ndarray,
        ids: np.ndarray,
        obstacle_hist: np.ndarray,
        lags: int,
        grid_rows: np.ndarray,
    ) -> None:
        """Rewrites the agent channel on each agent's own current and past cells.

        `ids` are the active agents, `grid_rows` their rows in `grid`.

        Those cells must show only what *other* units left there. At any one lag a cell held at
        most one agent, so a per-lag owner map tells, for each own cell, which other agent (if
        any) was there and how recently: the cell's value is the most recent such visit. In the
        reference encoding dynamic obstacles share the channel and are added back.
        """
        owners, lag_idx = self._owners, self._lag_idx
        # hist: (k, Na) cells of the active agents `ids`; only active agents carry a trail.
        owners[lag_idx, hist] = ids
        seen = owners[:, hist]  # (lag l, own lag k, Na): who stood on my lag-k cell at lag l
        owners[lag_idx, hist] = -1  # leave the scratch map clean for the next call
        others = (seen >= 0) & (seen != ids)
        # Most recent visit by another agent: one reduction over the lags (numpy 2's max along a
        # short leading axis is 2-10x faster than a pairwise maximum per lag, measured).
        value = (others * self._lag_column).max(axis=0)
        if self.encoding == "reference":
            obstacle_value = np.zeros(self.grid_map.num_cells, dtype=np.float32)
            np.maximum.at(
                obstacle_value,
                obstacle_hist.ravel(),
                np.repeat(self._lag_values, obstacle_hist.shape[1]),
            )
            np.maximum(value, obstacle_value[hist], out=value)
        r = self.radius
        drow = self._rows[hist]  # (k, Na), then as window offsets from the current cell
        drow -= drow[0] - r
        dcol = self._cols[hist]
        dcol -= dcol[0] - r
        who = grid_rows[None, :]
        if lags - 1 > r:  # past cells are at most lags - 1 moves away: inside unless r is tiny
            inside = (np.abs(drow - r) <= r) & (np.abs(dcol - r) <= r)
            who, drow, dcol = np.broadcast_to(who, hist.shape)[inside], drow[inside], dcol[inside]
            value = value[inside]
        grid[who, self._agent_ch, drow, dcol] = value
