"""Each agent's route to its goal: static shortest paths, or re-planned around finished agents.

A finished agent (on its goal, or out of budget) stays where it is for good (`finished_agents:
block`), so a shortest path through its cell is no path at all: the agents behind it are told to
walk into a wall. With `route_planning: around_finished` every agent whose current shortest path
runs through a newly frozen cell gets its distance field re-computed on the map without the
frozen cells, so its guidance path, sub-goal and remaining distance show the detour (the paper
re-plans the guidance path around units in view; finished agents are the units that never move
again).

The re-planning is lazy and exact where it is read. Agent `i`'s tables are valid for the frozen
set at its last re-plan. A cell `c` frozen since then can only change what `i` sees if `c` lies on
a shortest path from `i`'s current cell `p`: `d_i(c) + d(c, p) = d_i(p)`. The test uses the
straight-line move count (Chebyshev, or Manhattan for 4-connected moves) for `d(c, p)`, a lower
bound, so it never misses such a cell. Each step tests the (agents x frozen cells) pairs in one
lookup and re-plans only the agents it flags: a few breadth-first searches per arrival. An agent
walled in by frozen cells keeps its static route, the only one its goal has, and is never
re-planned again: frozen cells stay, so its part of the map never reaches its goal again.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.distance_fields import UNREACHABLE, DistanceOracle

PLANNING_MODES = ("static", "around_finished")
# Version of an agent walled in for good: newer than any count of frozen cells.
_WALLED = np.iinfo(np.int64).max


class AgentRoutes:
    """Distance-to-goal and next-cell lookups for the `N` agents of one world.

    Args:
        oracle: the static distance tables of the world's map.
        mode: `"static"` (shortest paths on the static map, the tables shared by every world) or
            `"around_finished"` (module docstring).

    Attributes:
        replans: number of agent re-plans in the current episode (a diagnostic).

    In `around_finished` mode each world holds its own two `(N, H*W)` int32 tables (2.7 MB each
    for 175 agents on 60 x 65), copied from the shared ones at every reset.
    """

    def __init__(self, oracle: DistanceOracle, mode: str = "static"):
        if mode not in PLANNING_MODES:
            raise ValueError(f"route_planning must be one of {PLANNING_MODES}, got {mode!r}")
        self.oracle = oracle
        self.mode = mode
        self.replans = 0

    def reset(self, goals: np.ndarray) -> None:
        """Starts an episode with `(N,)` flat goal cells (no agent finished yet)."""
        oracle = self.oracle
        self.goals = goals
        self.slots = oracle.slots(goals, holder=self)
        self._rows = np.arange(goals.size)
        self.replans = 0
        if self.mode == "static":
            # Rows of the shared tables: no per-episode copy.
            self.dist, self.next = oracle.dist, oracle.next
            self._index = self.slots
            return
        self.dist = oracle.dist[self.slots]  # (N, H*W) copies, rewritten row by row
        self.next = oracle.next[self.slots]
        self._index = self._rows
        self._blocked = np.zeros(oracle.grid_map.num_cells, dtype=bool)
        self._frozen: list[int] = []  # frozen cells in the order they froze
        self._version = np.zeros(goals.size, dtype=np.int64)  # frozen count at last plan

    def retarget(self, agents: np.ndarray, goals: np.ndarray) -> None:
        """Gives some agents new goal cells (lifelong tasks): their routes start over.

        Args:
            agents: `(K,)` distinct agent indices.
            goals: `(K,)` their new flat goal cells.
        """
        self.goals = self.goals.copy()
        self.goals[agents] = goals
        # Slots of every agent, not only of `agents`: the call pins the rows this world's agents
        # read, on a map too large for the cache to keep every goal's (`DistanceOracle.slots`).
        self.slots = self.oracle.slots(self.goals, holder=self)
        if self.mode == "static":
            # The oracle's tables may have grown (new arrays) for the new goals.
            self.dist, self.next = self.oracle.dist, self.oracle.next
            self._index = self.slots
            return
        self.dist[agents] = self.oracle.dist[self.slots[agents]]
        self.next[agents] = self.oracle.next[self.slots[agents]]
        # Every frozen cell is new to the new route, so the next update tests them all.
        self._version[agents] = 0

    def distance(self, cells: np.ndarray) -> np.ndarray:
        """Moves from `cells` to each agent's goal: `(N,)` or `(N, K)` cells, same shape out."""
        rows = self._index if cells.ndim == 1 else self._index[:, None]
        return self.dist[rows, cells]

    def next_cell(self, cells: np.ndarray) -> np.ndarray:
        """`(N,)` the next cell on each agent's route from `(N,)` cells."""
        return self.next[self._index, cells]

    def update(self, pos: np.ndarray, active: np.ndarray, frozen: np.ndarray) -> None:
        """Takes in this step's finished agents and re-plans the agents whose route they cut.

        Args:
            pos: `(N,)` flat cells now.
            active: `(N,)` bool, agents still acting.
            frozen: `(N,)` bool, agents that finished in this step (arrived or timed out); they
                block their cell from now on.
        """
        if self.mode == "static":
            return
        if frozen.any():
            cells = pos[frozen]
            self._frozen.extend(cells.tolist())
            self._blocked[cells] = True
        total = len(self._frozen)
        stale = active & (self._version < total)
        if not stale.any():
            return
        who = np.flatnonzero(stale)
        cells = np.asarray(self._frozen, dtype=np.int64)  # (F,)
        here = pos[who]
        d_here = self.dist[who, here]  # (S,)
        d_cell = self.dist[who[:, None], cells[None, :]]  # (S, F)
        gm = self.oracle.grid_map
        d_row = np.abs(gm.cell_rows[cells][None, :] - gm.cell_rows[here][:, None])  # (S, F)
        d_col = np.abs(gm.cell_cols[cells][None, :] - gm.cell_cols[here][:, None])
        d_between = np.maximum(d_row, d_col) if self.oracle.connectivity == 8 else d_row + d_col
        newer = np.arange(total)[None, :] >= self._version[who][:, None]
        on_route = newer & (d_cell + d_between <= d_here[:, None]) & (d_here < UNREACHABLE)[:, None]
        replan = who[on_route.any(axis=1)]
        if replan.size == 0:
            return
        dist, nxt = self.oracle.tables_without(self.goals[replan], self._blocked)
        reachable = dist[np.arange(replan.size), pos[replan]] < UNREACHABLE
        ok = replan[reachable]
        self.dist[ok] = dist[reachable]
        self.next[ok] = nxt[reachable]
        self._version[ok] = total
        walled = replan[~reachable]
        self.dist[walled] = self.oracle.dist[self.slots[walled]]
        self.next[walled] = self.oracle.next[self.slots[walled]]
        self._version[walled] = _WALLED
        self.replans += int(replan.size)
