"""LRA* that looks K steps ahead: a space-time plan against the obstacles' forecast occupancy.

LRA* (`policies.lra_star`) picks, among the free neighbour cells and staying, the one closest to
the goal, and only avoids the cell an obstacle will enter next if it keeps its heading. It walks
into an aisle an obstacle is about to come down and is stuck there until its budget runs out
(obstacles never step back). `LookaheadPolicy` replaces the distance of each candidate move by
its value in a space-time dynamic programme over the next `K` steps in a window around the
agent: every step before arrival costs 1 (moving or waiting; the goal absorbs), entering a cell costs `risk` times its forecast
occupancy at that step (`env.obstacle_forecast`), the first step may not enter a cell held now
(the world's rule), and after `K` steps the remaining route distance is the cost-to-go. So an
agent waits, side-steps or backs out when an obstacle is forecast on its way, and goes ahead when
the way is clear. Everything else (agitation while blocked, backtrack cost, yielding) is LRA*'s.

The programme runs for all agents at once: `(N, L, A)` arrays per step, `L = (2K + 1)^2` window
cells, `A` actions; numpy only.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.grid_map import action_deltas
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.obstacle_forecast import MotionModel, ObstacleForecast
from rllib_abmapper.policies.lra_star import LRAStarPolicy

__all__ = ["LookaheadPolicy", "lookahead_costs"]


def lookahead_costs(
    world: GridWorld, forecast: ObstacleForecast, risk: float, held: np.ndarray
) -> np.ndarray:
    """`(N, A)` cost of each first action: K-step space-time cost plus route distance after.

    Args:
        world: the world in its current state.
        forecast: the obstacle forecast of `world`'s map (its `horizon` is K).
        risk: cost of entering a cell per unit of forecast occupancy.
        held: `(H*W,)` bool, cells held now by any unit (the first step may not enter them).

    Returns:
        `(N, A)` float64, `inf` for moves onto static cells or off the map, and for first
        moves into `held` cells.
    """
    gm, k_steps = world.grid_map, forecast.horizon
    table = world.neighbours  # (H*W, A)
    n, a = world.num_agents, table.shape[1]
    radius = k_steps
    side = 2 * radius + 1
    dr, dc = np.divmod(np.arange(side * side), side)
    dr, dc = dr - radius, dc - radius  # (L,) offsets of the window cells
    rows = gm.cell_rows[world.cells][:, None] + dr  # (N, L)
    cols = gm.cell_cols[world.cells][:, None] + dc
    inside = (rows >= 0) & (rows < gm.height) & (cols >= 0) & (cols < gm.width)
    cells = np.where(inside, rows * gm.width + cols, 0)
    free = inside & ~gm.obstacles.ravel()[cells]
    target = np.where(free[:, :, None], table[cells], -1)  # (N, L, A)
    valid = target >= 0
    safe = np.where(valid, target, 0)
    # Window index of each target, or -1 when it leaves the window.
    deltas = action_deltas(4 if a == 5 else 8)
    t_dr = dr[:, None] + deltas[None, :, 0]  # (L, A)
    t_dc = dc[:, None] + deltas[None, :, 1]
    in_window = (np.abs(t_dr) <= radius) & (np.abs(t_dc) <= radius)
    local = np.where(in_window, (t_dr + radius) * side + (t_dc + radius), 0)  # (L, A)
    dist = world.route_distance(safe.reshape(n, -1)).reshape(n, side * side, a).astype(float)
    occupancy = forecast.occupancy(world.obstacle_cells, world.previous_obstacle_cells, held)
    rows_idx = np.arange(n)[:, None, None]
    # Cost-to-go after the last step: the route distance of the window cell.
    value = world.route_distance(cells).astype(np.float64)  # (N, L)
    value[~free] = np.inf
    # The goal absorbs: an agent that enters it is finished and pays nothing more, so arriving
    # sooner is cheaper than arriving at the last step.
    at_goal = value == 0
    for k in range(k_steps - 1, -1, -1):
        # A target outside the window is out of reach within K steps from the centre; its
        # route distance keeps the array finite.
        ahead = np.where(in_window[None], value[rows_idx, local[None]], dist)
        step = 1.0 + risk * occupancy[k][safe] + ahead  # (N, L, A)
        if k == 0:
            step[:, :, 1:] += np.where(held[safe[:, :, 1:]], np.inf, 0.0)
        step[~valid] = np.inf
        if k == 0:
            centre = radius * side + radius
            return step[:, centre, :]
        value = step.min(axis=2)
        value[at_goal] = 0.0
    raise AssertionError("unreachable: the horizon is at least 1")


class LookaheadPolicy(LRAStarPolicy):
    """LRA* whose candidate moves are scored by a K-step plan against the obstacle forecast.

    Args:
        horizon: steps `K` the plan looks ahead (also the window radius).
        risk: cost of entering a cell per unit of forecast occupancy (1 = one step of delay).
        model: the obstacles' motion model, `"fit"` (shipped table) or `"heading"`.
        **lra_star: the arguments of `LRAStarPolicy` (agitation, yielding, seed, ...).

    Example:
        >>> world = GridWorld({"scenario": "tiny", "seed": 0})
        >>> _ = world.reset()
        >>> policy = LookaheadPolicy(horizon=3, seed=0)
        >>> while not world.episode_over:
        ...     _ = world.step(policy.act(world))
        >>> 0.0 <= world.metrics()["success_rate"] <= 1.0
        True
    """

    def __init__(self, horizon: int = 4, risk: float = 2.0, model: str = "fit", **lra_star):
        super().__init__(**lra_star)
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if model not in ("fit", "heading"):
            raise ValueError(f"model must be 'fit' or 'heading', got {model!r}")
        self.horizon = horizon
        self.risk = risk
        self.model = model
        self._forecasts: dict[int, ObstacleForecast] = {}

    def _forecast(self, world: GridWorld) -> ObstacleForecast:
        key = id(world.grid_map)
        if key not in self._forecasts:
            model = MotionModel.named(self.model, 4 if world.num_actions == 5 else 8)
            self._forecasts = {
                key: ObstacleForecast(world.grid_map, world.neighbours, model, self.horizon)
            }
        return self._forecasts[key]

    def candidate_costs(self, world: GridWorld, candidates: np.ndarray) -> np.ndarray:
        """`(N, A)` lookahead costs (`lookahead_costs`) in place of LRA*'s route distances."""
        held = np.zeros(world.grid_map.num_cells, dtype=bool)
        blocking = world.active | (world.config.finished_agents == "block")
        if self.shield == "pibt":  # the shield sees team mates' cells itself (pushes)
            blocking &= ~world.active
        held[world.cells[blocking]] = True
        held[world.obstacle_cells] = True
        costs = lookahead_costs(world, self._forecast(world), self.risk, held)
        # LRA* masks blocked moves itself; keep them finite here so its mask decides.
        return np.where(np.isfinite(costs), costs, 1e9)
