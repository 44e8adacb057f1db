"""Non-cooperative moving obstacles that walk to random goals with Local Repair A* (LRA*).

LRA* (Silver 2005): follow a shortest path to the goal, ignoring other units until the next cell
is blocked, then re-plan locally around the blocker, with a little random agitation so that two
units blocking each other do not repeat the same choice forever. Here the shortest path is the
goal's distance field (`DistanceOracle`), and the local re-plan picks, among the free neighbour
cells and staying, the one with the smallest distance to the goal plus uniform noise.

A share of the obstacles (`blind_fraction`) is blind to agents: they do not plan around agents
and wait when an agent stands in their next cell, and only after `patience` steps of waiting do
they go around it. No obstacle ever enters a cell held by a unit at the previous step.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.distance_fields import DistanceOracle
from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.move_conflicts import crossed, crossing_keys, step_key_tables

# Extra cost of stepping back onto the previous cell during a local re-plan: discourages
# two-cell back-and-forth without forbidding it in dead ends.
_BACKTRACK_COST = 0.5


class DynamicObstacles:
    """The moving obstacles of one world: state and the vectorized LRA* step.

    Args:
        grid_map: the static map.
        oracle: distance fields of that map (shared with the agents' planning).
        count: number of obstacles `M`.
        blind_fraction: share of obstacles that are blind to agents.
        patience: steps a blind obstacle waits behind an agent before going around it.
        agitation: width of the uniform noise added to distances in a local re-plan.
        trail_length: how many past positions `trail` keeps (at least 1: a local re-plan avoids
            stepping straight back).

    Attributes:
        pos: `(M,)` flat cells at the current step.
        goal: `(M,)` flat goal cells.
        trail: `(trail_length, M)` past cells, index 0 the most recent.
        blind: `(M,)` bool.
        last_keys: `(M,)` diagonal-crossing keys of the last step's moves (-1 where none).
    """

    def __init__(
        self,
        grid_map: GridMap,
        oracle: DistanceOracle,
        count: int,
        blind_fraction: float,
        patience: int,
        agitation: float,
        trail_length: int,
    ):
        self.grid_map = grid_map
        self.oracle = oracle
        self.count = count
        self.blind_fraction = blind_fraction
        self.patience = patience
        self.agitation = agitation
        if trail_length < 1:
            raise ValueError(f"trail_length must be at least 1, got {trail_length}")
        self.trail_length = trail_length
        # The oracle's move rules (connectivity, diagonal corners) are the obstacles' too.
        self._neighbours = grid_map.neighbours(oracle.connectivity, oracle.diagonal_corners)
        self._components = grid_map.components(oracle.connectivity, oracle.diagonal_corners)
        # The local re-plan's lookups: each move's cell (0 where blocked, masked by `_open`).
        moves = (oracle.connectivity, oracle.diagonal_corners)
        self._open = grid_map.derived(("open_moves", *moves), lambda: self._neighbours >= 0)
        self._safe = grid_map.derived(
            ("safe_moves", *moves), lambda: np.where(self._open, self._neighbours, 0)
        )
        self._key_tables = step_key_tables(grid_map.width)

    def reset(
        self,
        rng: np.random.Generator,
        forbidden_start: np.ndarray,
        forbidden_goal: np.ndarray,
        positions: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> None:
        """Places the obstacles and draws their goals.

        Args:
            rng: the world's random generator.
            forbidden_start: `(H*W,)` bool, cells an obstacle may not start on (agents' starts).
            forbidden_goal: `(H*W,)` bool, cells never used as obstacle goals (agents' goals, so a
                finished agent never sits on an obstacle's goal).
            positions: optional `(M,)` flat start cells (scripted tests).
            goals: optional `(M,)` flat goal cells.
        """
        m = self.count
        if positions is None:
            # What np.setdiff1d returns (free cells are sorted and distinct), without its sort.
            free = self.grid_map.free_cells
            candidates = free[~forbidden_start[free]]
            if candidates.size < m:
                raise ValueError(
                    f"num_dynamic_obstacles: {m} obstacles do not fit in the "
                    f"{candidates.size} free cells left by the agents"
                )
            positions = rng.choice(candidates, size=m, replace=False)
        self.pos = np.asarray(positions, dtype=np.int64).copy()
        self._goal_pool = self.grid_map.free_cells[~forbidden_goal[self.grid_map.free_cells]]
        self._agent_goals = np.flatnonzero(forbidden_goal)
        self.goal = np.empty(m, dtype=np.int64)
        self.slot = np.zeros(m, dtype=np.int64)
        if goals is None:
            self._draw_goals(rng, np.ones(m, dtype=bool))
        else:
            self.goal[:] = goals
            self.slot[:] = self.oracle.slots(self.goal, keep=self._agent_goals, holder=self)
        self.trail = np.repeat(self.pos[None], self.trail_length, axis=0)
        self.blind = rng.random(m) < self.blind_fraction
        self.waited = np.zeros(m, dtype=np.int64)
        self.last_keys = np.full(m, -1, dtype=np.int64)

    def _draw_goals(self, rng: np.random.Generator, which: np.ndarray) -> None:
        """New random goals for the obstacles in `which`, in their own connected component."""
        idx = drawing = np.flatnonzero(which)
        pool = self._goal_pool
        comp = self._components
        for _ in range(64):  # rejection rounds: all obstacles share a component on most maps
            if idx.size == 0 or pool.size == 0:
                break
            draw = pool[rng.integers(0, pool.size, size=idx.size)]
            here = self.pos[idx]
            ok = (comp[draw] == comp[here]) & (draw != here)
            self.goal[idx[ok]] = draw[ok]
            idx = idx[~ok]
        # Left after the random rounds: obstacles in small pockets. Search their pocket; an
        # obstacle with no other allowed cell in reach idles where it is.
        for i in idx.tolist():
            options = pool[(comp[pool] == comp[self.pos[i]]) & (pool != self.pos[i])]
            self.goal[i] = rng.choice(options) if options.size else self.pos[i]
        live = np.concatenate([self.goal, self._agent_goals])
        self.slot[drawing] = self.oracle.slots(self.goal[drawing], keep=live, holder=self)

    def step(self, rng: np.random.Generator, agent_occupied: np.ndarray) -> np.ndarray:
        """Moves every obstacle one step; returns the `(M,)` cells they held before it.

        Args:
            rng: the world's random generator.
            agent_occupied: `(H*W,)` bool, cells held by agents at the current step.
        """
        m = self.count
        prev = self.pos.copy()
        if m == 0:
            return prev
        arrived = self.pos == self.goal
        if arrived.any():
            self._draw_goals(rng, arrived)

        occupied = agent_occupied.copy()
        occupied[self.pos] = True
        preferred = self.oracle.next[self.slot, self.pos]
        blocked = (preferred != self.pos) & occupied[preferred]
        waiting = blocked & self.blind & agent_occupied[preferred] & (self.waited < self.patience)
        repair = blocked & ~waiting & ~arrived

        target = np.where(arrived | waiting, self.pos, preferred)
        if repair.any():
            target[repair] = self._local_repair(rng, np.flatnonzero(repair), occupied)

        moving = target != self.pos
        cells = self.grid_map.num_cells
        # Vertex conflicts: the contender with the highest random priority goes, the others wait.
        priority = np.where(moving, rng.random(m), -1.0)
        best = np.full(cells, -1.0)
        np.maximum.at(best, target, priority)
        moving &= priority == best[target]
        keys = np.where(moving, self._crossing_keys(target), -1)
        crossing = crossed(keys, keys, cells)
        moving &= ~crossing
        keys[crossing] = -1
        target = np.where(moving, target, self.pos)

        self.waited = np.where(moving, 0, self.waited + (blocked & ~arrived))
        self.last_keys = keys
        self.trail[1:] = self.trail[:-1]
        self.trail[0] = self.pos
        self.pos = target
        return prev

    def _crossing_keys(self, target: np.ndarray) -> np.ndarray:
        """`(M,)` `crossing_keys` of the moves from `pos` to the neighbour (or own) cells `target`."""
        if self._key_tables is None:
            return crossing_keys(self.pos, target, self.grid_map)
        scale, offset = self._key_tables
        step = target - self.pos
        return scale[step] * np.minimum(self.pos, target) + offset[step]

    def _local_repair(
        self, rng: np.random.Generator, idx: np.ndarray, occupied: np.ndarray
    ) -> np.ndarray:
        """Best free neighbour (or stay) by distance-to-goal + noise for the obstacles `idx`."""
        here = self.pos[idx]
        cand = self._safe[here]  # (K, A), column 0 = stay; blocked moves masked by `valid`
        valid = self._open[here] & ~occupied[cand]
        valid[:, 0] = True  # staying is always possible (its own cell reads as occupied)
        dist = self.oracle.dist[self.slot[idx, None], cand].astype(np.float64)
        score = dist + self.agitation * rng.random(cand.shape)
        score += _BACKTRACK_COST * (cand == self.trail[0, idx, None])
        score[~valid] = np.inf
        # The chosen entry is valid (staying always is), so it is a real neighbour cell.
        return cand[np.arange(idx.size), np.argmin(score, axis=1)]
