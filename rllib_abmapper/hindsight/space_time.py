"""Space-time reachability on a grid under the world's move rules, for every plan of `hindsight`.

Units (dynamic obstacles, already planned agents) are given by the cells they hold at every time
step, `held (T + 1, H*W)`, and the diagonal moves they make in each step, `crossing (T + 1, 2*H*W
+ 1)` (row `t`: the step from `t - 1` to `t`). A planned agent's step from cell `a` at `t - 1` to
cell `b` at `t` is compatible with them when

* `b` is neither held at `t - 1` nor at `t` (the world's rule: no entering a cell held at the
  previous step or entered now),
* `a` is not held at `t` (the same rule the other way round: no unit enters the cell the agent
  holds; a unit staying while another enters its cell is a vertex conflict),
* the move does not cross a unit's diagonal move of the same step.

So the set of cells an agent can hold at `t` is one dilation of its set at `t - 1` (its own
moves, staying included) with the blocked cells removed: a handful of numpy gathers per time
step for every cell at once, and, with agents as bits of a byte array, for all agents at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rllib_abmapper.env.grid_map import GridMap, action_deltas
from rllib_abmapper.env.move_conflicts import crossing_keys


@dataclass
class Occupancy:
    """What moving units hold over time, as the reachability step reads it.

    Attributes:
        held: `(T + 1, H*W)` bool, cells held at each time step.
        crossing: `(T + 1, 2*H*W + 1)` bool, the crossing keys (`move_conflicts.crossing_keys`)
            of the diagonal moves made in the step that ends at each time; the last column is
            never set (the index of "no diagonal").
    """

    held: np.ndarray
    crossing: np.ndarray

    @classmethod
    def empty(cls, horizon: int, grid_map: GridMap) -> Occupancy:
        """Nothing held for times `0..horizon`."""
        cells = grid_map.num_cells
        return cls(
            np.zeros((horizon + 1, cells), dtype=bool),
            np.zeros((horizon + 1, 2 * cells + 1), dtype=bool),
        )

    @classmethod
    def of_trajectories(cls, cells: np.ndarray, grid_map: GridMap) -> Occupancy:
        """The occupancy of units whose `(T + 1, K)` flat cells over time are given."""
        occupancy = cls.empty(cells.shape[0] - 1, grid_map)
        for k in range(cells.shape[1]):
            occupancy.add(cells[:, k], grid_map)
        return occupancy

    def add(self, path: np.ndarray, grid_map: GridMap) -> None:
        """Adds one unit that holds `path[t]` at time `t` (`(T + 1,)` flat cells)."""
        times = np.arange(path.size)
        self.held[times, path] = True
        keys = crossing_keys(path[:-1], path[1:], grid_map)
        moved = keys >= 0
        self.crossing[times[1:][moved], keys[moved]] = True


class SpaceTimeMoves:
    """The move table of one map read backwards, and the reachability step over it.

    Args:
        grid_map: the static map.
        neighbours: its `(H*W, A)` neighbour table (`GridMap.neighbours`, the world's
            `neighbours`): 4- and 8-connected worlds plan with their own moves.

    Attributes:
        pred: `(H*W, A)` the cell from which action `a` leads to each cell (the cell itself for
            `a = 0`), or `H*W`, a padding cell never reachable, where there is no such move.
        cross_index: `(H*W, A)` the column of `Occupancy.crossing` that marks a diagonal move this
            move would cross (`2*H*W`, never set, for straight moves and stays).
    """

    def __init__(self, grid_map: GridMap, neighbours: np.ndarray):
        self.grid_map = grid_map
        self.num_cells = cells = grid_map.num_cells
        deltas = action_deltas(4 if neighbours.shape[1] == 5 else 8)
        # Moves are symmetric (both cells free and inside), so the cell action `a` comes from
        # is the one the opposite action leads to.
        opposite = [int(np.flatnonzero((deltas == -d).all(axis=1))[0]) for d in deltas]
        pred = neighbours[:, opposite]
        here = np.broadcast_to(np.arange(cells)[:, None], pred.shape)
        keys = crossing_keys(np.where(pred >= 0, pred, here).ravel(), here.ravel(), grid_map)
        keys = np.where(pred >= 0, keys.reshape(pred.shape), -1)
        self.pred = np.where(pred >= 0, pred, cells)
        self.cross_index = np.where(keys >= 0, keys ^ 1, 2 * cells)

    def step(
        self,
        reach: np.ndarray,
        held_before: np.ndarray,
        held_now: np.ndarray,
        crossing_now: np.ndarray,
    ) -> np.ndarray:
        """The cells reachable at `t` from those reachable at `t - 1`.

        Args:
            reach: `(H*W,)` bool, or `(H*W, B)` uint8 whose bits are `8 * B` agents: the cells
                reachable at `t - 1`.
            held_before: `(H*W,)` bool, cells held by units at `t - 1`.
            held_now: `(H*W,)` bool, cells held at `t`.
            crossing_now: `(2*H*W + 1,)` bool, the units' diagonal moves of the step (a row of
                `Occupancy.crossing`).

        Returns:
            The reachable cells at `t`, of the shape and dtype of `reach`.
        """
        source = np.zeros((self.num_cells + 1, *reach.shape[1:]), dtype=reach.dtype)
        source[:-1] = reach
        source[:-1][held_now] = 0  # a unit enters the cell: nothing may stay or leave from it
        out = np.zeros_like(reach)
        for a in range(self.pred.shape[1]):
            arrive = source[self.pred[:, a]]
            arrive[crossing_now[self.cross_index[:, a]]] = 0
            out |= arrive
        out[held_before | held_now] = 0
        return out
