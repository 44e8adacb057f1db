"""Egocentric observations for all agents at once.

Each agent sees a `(C, V, V)` window centred on itself, `V = 2 * radius + 1`, plus a small vector.
Cells outside the map read as static obstacles. Two encodings:

`default` (5 channels, one per kind of thing):
    0. static obstacles, off-map cells, and finished agents that still block (they never move again)
    1. other active agents: 1.0 where one stands now, fading `1 - k / (L + 1)` where one stood `k`
       steps ago (k = 1..L, L = `trail_length`, 0.75 / 0.5 / 0.25 for L = 3); the agent's own
       trail is left out
    2. dynamic obstacles, with the same fading trails
    3. the guidance path: the next `guidance_length` cells of a shortest path to the goal (1.0)
    4. the sub-goal, 3 cells ahead on the guidance path (or the goal when closer) (1.0)
    vector (5,): sub-goal offset `(drow / 3, dcol / 3)`, its angle `atan2(drow, dcol) / pi`,
    remaining shortest-path distance over the initial one (clipped to 2), and the share of the
    agent's step budget left.

`reference` (3 channels, the authors' layout, SPEC section 2):
    0. static obstacles / off-map and all other agents (1.0)
    1. dynamic obstacles and other active agents with fading trails
    2. guidance path (0.5) and sub-goal (1.0)
    vector (3,): `(dx / 20, dy / 20, atan2(dy, dx))` to the sub-goal, with `x` the column and
    `y` the row offset.

All window gathering is one fancy-index into a sliding-window view of padded global layers; the
per-agent pieces (path, sub-goal, removing an agent's own trail) are batched scatters.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from rllib_abmapper.env.grid_map import GridMap

ENCODINGS = ("default", "reference")
SUBGOAL_AHEAD = 3


class ObservationBuilder:
    """Builds `(N, C, V, V)` windows and `(N, D)` vectors from the world's arrays.

    Args:
        grid_map: the static map.
        radius: window radius `r` (`V = 2r + 1`).
        encoding: `"default"` or `"reference"` (module docstring).
        trail_length: number of past positions drawn as fading trails.
    """

    def __init__(self, grid_map: GridMap, radius: int, encoding: str, trail_length: int):
        if encoding not in ENCODINGS:
            raise ValueError(f"observation must be one of {ENCODINGS}, got {encoding!r}")
        self.grid_map = grid_map
        self.radius = radius
        self.encoding = encoding
        self.trail_length = trail_length
        self.size = 2 * radius + 1
        self.num_channels = 5 if encoding == "default" else 3
        self.vector_size = 5 if encoding == "default" else 3
        h, w, r = grid_map.height, grid_map.width, radius
        self._padded_width = w + 2 * r
        # (H+2r, W+2r, C) global layers; channel 0 starts as static + off-map.
        self._base = np.zeros((h + 2 * r, w + 2 * r, self.num_channels), dtype=np.float32)
        self._base[..., 0] = 1.0
        self._base[r : r + h, r : r + w, 0] = grid_map.obstacles
        self._layers = self._base.copy()
        self._flat = self._layers.reshape(-1, self.num_channels)
        # (H, W, C, V, V) view: window of cell (row, col) = windows[row, col].
        self._windows = sliding_window_view(self._layers, (self.size, self.size), axis=(0, 1))
        rows, cols = np.divmod(np.arange(grid_map.num_cells), w)
        self._padded = (rows + r) * self._padded_width + (cols + r)
        self._rows, self._cols = rows, cols
        # Trail value per lag: index 0 = now.
        self._lag_values = (
            1.0 - np.arange(trail_length + 1, dtype=np.float32) / (trail_length + 1)
        ).astype(np.float32)
        self._owners = np.full((trail_length + 1, grid_map.num_cells), -1, dtype=np.int64)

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
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observations of every agent.

        Args:
            agent_hist: `(L + 1, N)` flat cells, row 0 now, row k k steps ago.
            active: `(N,)` bool, agents still acting.
            frozen_blocking: `(N,)` bool, finished agents that stay on the grid.
            obstacle_pos: `(M,)` flat cells of the dynamic obstacles.
            obstacle_trail: `(L, M)` their past cells, row 0 the most recent.
            path: `(N, K + 1)` flat cells of each agent's guidance path, column 0 its own cell.
            progress: `(N,)` remaining over initial shortest-path distance.
            time_left: `(N,)` share of the step budget left.

        Returns:
            `(grid, vector)`: `(N, C, V, V)` and `(N, D)` float32.
        """
        n = agent_hist.shape[1]
        r, pw = self.radius, self._padded_width
        pad = self._padded
        layers = self._flat
        np.copyto(self._layers, self._base)
        here = agent_hist[0]
        act_hist = agent_hist[:, active]
        ref = self.encoding == "reference"
        agent_ch = 1

        # Finished agents: obstacles to everyone (default) / "agents" (reference, with all agents).
        layers[pad[here[frozen_blocking]], 0] = 1.0
        if ref:
            layers[pad[act_hist[0]], 0] = 1.0
        # Fading trails; later (more recent) writes overwrite older ones, so each cell keeps
        # the value of its most recent visit.
        obstacle_ch = 1 if ref else 2
        for lag in range(self.trail_length, 0, -1):
            layers[pad[act_hist[lag]], agent_ch] = self._lag_values[lag]
            layers[pad[obstacle_trail[lag - 1]], obstacle_ch] = self._lag_values[lag]
        layers[pad[act_hist[0]], agent_ch] = 1.0
        layers[pad[obstacle_pos], obstacle_ch] = 1.0

        rows, cols = self._rows[here], self._cols[here]
        grid = self._windows[rows, cols]  # (N, C, V, V), a copy
        idx = np.arange(n)
        self._remove_own_trail(grid, agent_hist, active, obstacle_pos, obstacle_trail, idx)
        if ref:
            grid[idx, 0, r, r] = 0.0

        # Guidance path and sub-goal, as offsets from the agent's cell.
        prow = self._rows[path] - rows[:, None] + r
        pcol = self._cols[path] - cols[:, None] + r
        inside = (prow >= 0) & (prow < self.size) & (pcol >= 0) & (pcol < self.size)
        path_ch = 2 if ref else 3
        ii = np.broadcast_to(idx[:, None], path.shape)
        grid[ii[inside], path_ch, prow[inside], pcol[inside]] = 0.5 if ref else 1.0
        sub = path[:, min(SUBGOAL_AHEAD, path.shape[1] - 1)]
        drow = (self._rows[sub] - rows).astype(np.float32)
        dcol = (self._cols[sub] - cols).astype(np.float32)
        sub_ch = 2 if ref else 4
        grid[idx, sub_ch, (drow + r).astype(np.int64), (dcol + r).astype(np.int64)] = 1.0

        if ref:
            vector = np.stack([dcol / 20.0, drow / 20.0, np.arctan2(drow, dcol)], axis=1)
        else:
            vector = np.stack(
                [
                    drow / SUBGOAL_AHEAD,
                    dcol / SUBGOAL_AHEAD,
                    np.arctan2(drow, dcol) / np.pi,
                    np.minimum(progress, 2.0),
                    time_left,
                ],
                axis=1,
            )
        del pw
        return grid, vector.astype(np.float32)

    def _remove_own_trail(
        self,
        grid: np.ndarray,
        agent_hist: np.ndarray,
        active: np.ndarray,
        obstacle_pos: np.ndarray,
        obstacle_trail: np.ndarray,
        idx: np.ndarray,
    ) -> None:
        """Rewrites the agent channel on each agent's own current and past cells.

        Those cells must show only what *other* units left there. At any one lag a cell held at
        most one agent, so a per-lag owner map tells, for each own cell, which other agent (if
        any) was there and how recently: the cell's value is the most recent such visit. In the
        reference encoding dynamic obstacles share the channel and are added back.
        """
        lags = self.trail_length + 1
        owners = self._owners
        owners.fill(-1)
        act_idx = idx[active]
        owners[np.arange(lags)[:, None], agent_hist[:, active]] = act_idx[None, :]
        seen = owners[:, agent_hist]  # (lags l, lags k, N): who stood at my lag-k cell at lag l
        others = (seen >= 0) & (seen != idx[None, None, :])
        value = np.max(np.where(others, self._lag_values[:, None, None], 0.0), axis=0)  # (k, N)
        r = self.radius
        here = agent_hist[0]
        drow = self._rows[agent_hist] - self._rows[here][None, :] + r  # (k, N)
        dcol = self._cols[agent_hist] - self._cols[here][None, :] + r
        inside = (drow >= 0) & (drow < self.size) & (dcol >= 0) & (dcol < self.size)
        if self.encoding == "reference":
            obstacle_value = np.zeros(self.grid_map.num_cells, dtype=np.float32)
            for lag in range(self.trail_length, 0, -1):
                obstacle_value[obstacle_trail[lag - 1]] = self._lag_values[lag]
            obstacle_value[obstacle_pos] = 1.0
            value = np.maximum(value, obstacle_value[agent_hist])
        # Only active agents carry a trail; a finished agent's window is left as drawn.
        mask = inside & active[None, :]
        kk = np.broadcast_to(idx[None, :], agent_hist.shape)
        grid[kk[mask], 1, drow[mask], dcol[mask]] = value[mask]
