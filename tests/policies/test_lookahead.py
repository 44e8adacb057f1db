"""LookaheadPolicy (policies/lookahead.py): LRA* scored by a K-step plan against the forecast."""

from __future__ import annotations

import numpy as np
from grid_helpers import RIGHT, UP_RIGHT, open_map, scripted

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.obstacle_forecast import MotionModel, ObstacleForecast
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.policies.lookahead import LookaheadPolicy, lookahead_costs


def held_cells(world: GridWorld) -> np.ndarray:
    held = np.zeros(world.grid_map.num_cells, dtype=bool)
    held[world.cells] = True
    held[world.obstacle_cells] = True
    return held


def test_a_move_into_an_obstacles_forecast_path_costs_its_risk():
    # The agent at (1, 1) heads right; an obstacle at (1, 3) walks left (it was at (1, 4)).
    world = scripted(open_map(3, 9), [[1, 1]], [[1, 8]], [[1, 4]], [[1, 0]], budget_factor=50.0)
    world.step(np.zeros(1, dtype=np.int64))  # the obstacle steps to (1, 3)
    assert world.obstacle_positions.tolist() == [[1, 3]]
    forecast = ObstacleForecast(
        world.grid_map, world.neighbours, MotionModel.heading(8), horizon=3, samples=4
    )
    costs = lookahead_costs(world, forecast, 10.0, held_cells(world))[0]
    # Straight on meets the obstacle at (1, 2) next step; up-right passes beside it.
    assert costs[RIGHT] - costs[UP_RIGHT] >= 9.0
    assert costs[UP_RIGHT] == costs[np.isfinite(costs)].min()


def test_without_obstacles_it_ranks_moves_as_lra_star_does():
    world = GridWorld({"scenario": "crowded_1", "num_dynamic_obstacles": 0, "seed": 1})
    world.reset(seed=1)
    forecast = ObstacleForecast(world.grid_map, world.neighbours, horizon=3)
    costs = lookahead_costs(world, forecast, 2.0, held_cells(world))
    cand = world.neighbours[world.cells]
    dist = world.route_distance(np.where(cand >= 0, cand, world.cells[:, None])).astype(float)
    free = np.isfinite(costs)
    # Away from the goal, each move's plan cost is its distance + 1 (K steps, K - 1 of progress).
    far = world.route_distance(world.cells) > 3
    assert np.array_equal(costs[far][free[far]], dist[far][free[far]] + 1)


def test_it_plays_crowded_episodes_about_as_well_as_lra_star():
    config = {"scenario": "crowded_1", "agent_conflicts": "yield", "map_seed": 3}
    report = evaluate(config, LookaheadPolicy(horizon=3, seed=0), episodes=4, seed=123)
    assert report.summary()["success_rate"]["mean"] > 0.85
