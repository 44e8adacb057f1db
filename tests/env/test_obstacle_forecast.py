"""Obstacle forecasts (env/obstacle_forecast.py): the motion models and the particle roll-out."""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import RIGHT, STAY, UP, UP_RIGHT, open_map
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.obstacle_forecast import (
    MotionModel,
    ObstacleForecast,
    fit_motion_model,
    free_patterns,
    last_actions,
)


def grid(ascii_map: str) -> GridMap:
    return GridMap(np.array([[c == "#" for c in row] for row in ascii_map.splitlines()]))


def flat(gm: GridMap, row: int, col: int) -> int:
    return row * gm.width + col


def test_last_actions_reads_each_move_and_a_stay():
    gm = grid(open_map(3, 3))
    before = np.array([flat(gm, 1, 1), flat(gm, 1, 1), flat(gm, 1, 1), flat(gm, 0, 0)])
    now = np.array([flat(gm, 0, 1), flat(gm, 1, 2), flat(gm, 0, 2), flat(gm, 0, 0)])
    assert last_actions(before, now, gm, 8).tolist() == [UP, RIGHT, UP_RIGHT, STAY]


def test_the_heading_model_runs_down_an_aisle_and_stops_at_its_wall():
    gm = grid(".....\n#####")  # an aisle of five cells, walls below
    forecast = ObstacleForecast(gm, gm.neighbours(8), horizon=4, samples=4)
    cells = forecast.particles(np.array([flat(gm, 0, 1)]), np.array([flat(gm, 0, 0)]))
    # Heading right: cols 2, 3, 4, then the map's edge: it stays on col 4.
    assert cells[:, 0, :].tolist() == [[c] * 4 for c in (2, 3, 4, 4)]


def test_the_first_step_never_enters_a_cell_held_now():
    gm = grid(open_map(3, 5))
    forecast = ObstacleForecast(gm, gm.neighbours(8), horizon=1, samples=8)
    held = np.zeros(gm.num_cells, dtype=bool)
    ahead = flat(gm, 1, 2)
    held[ahead] = True  # an agent stands where the obstacle is heading
    cells = forecast.particles(np.array([flat(gm, 1, 1)]), np.array([flat(gm, 1, 0)]), held)
    assert ahead not in cells.ravel().tolist()


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    side=st.integers(3, 8),
    density=st.floats(0.0, 0.4),
    count=st.integers(1, 6),
    horizon=st.integers(1, 6),
)
def test_particles_always_make_legal_moves_and_occupancy_is_a_probability(
    seed, side, density, count, horizon
):
    rng = np.random.default_rng(seed)
    blocked = rng.random((side, side)) < density
    gm = GridMap(blocked)
    free = gm.free_cells
    if free.size == 0:
        return
    table = gm.neighbours(8)
    now = rng.choice(free, size=min(count, free.size), replace=False)
    moves = table[now]
    before = np.array([rng.choice(row[row >= 0]) for row in moves])
    probs = rng.random((9, 256, 9)) + 0.01  # any model, fit or not
    model = MotionModel(probs / probs.sum(-1, keepdims=True), "random")
    forecast = ObstacleForecast(gm, table, model, horizon=horizon, samples=5)
    cells = forecast.particles(now, before)  # (K, M, S)
    path = np.concatenate([np.repeat(now[None, :, None], 5, axis=2), cells])
    for k in range(horizon):
        src, dst = path[k].ravel(), path[k + 1].ravel()
        assert ((table[src] == dst[:, None]).any(axis=1)).all()  # a move or a stay
    occ = forecast.occupancy(now, before)
    assert occ.shape == (horizon, gm.num_cells)
    assert (occ >= 0).all() and (occ <= 1).all()
    assert not occ[:, blocked.ravel()].any()  # never on a static obstacle
    assert np.allclose(occ.sum(axis=1), now.size) or (occ == 1).any()


def test_a_fit_recovers_the_process_that_made_the_trajectories():
    gm = grid(open_map(1, 12))
    # Obstacles that always walk right, each from its own start, until the edge.
    runs = [np.arange(s, s + 6)[:, None] for s in range(6)]
    model = fit_motion_model(runs, [gm] * len(runs), connectivity=8)
    pattern = free_patterns(gm.neighbours(8), np.array([flat(gm, 0, 5)]))[0]
    assert model.probs[RIGHT, pattern].argmax() == RIGHT
    assert model.probs[RIGHT, pattern, RIGHT] > 0.9
    assert np.allclose(model.probs.sum(-1), 1.0)


def test_a_model_saves_and_loads_as_plain_arrays(tmp_path):
    model = MotionModel.heading(8)
    model.save(tmp_path / "m.npz")
    back = MotionModel.load(tmp_path / "m.npz")
    assert np.array_equal(back.probs, model.probs) and back.name == "heading"
    np.savez(tmp_path / "bad.npz", probs=np.zeros((3, 3)), name=np.array("x"))
    with pytest.raises(ValueError, match="not a motion model"):
        MotionModel.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "obj.npz", probs=np.array([{}], dtype=object), name=np.array("x"))
    with pytest.raises(ValueError):  # an object array would need pickle: refused
        MotionModel.load(tmp_path / "obj.npz")


def test_the_shipped_model_is_a_valid_table_for_each_connectivity():
    for connectivity, actions in ((8, 9), (4, 5)):
        model = MotionModel.shipped(connectivity)
        assert model.probs.shape == (actions, 2 ** (actions - 1), actions)
        assert np.allclose(model.probs.sum(-1), 1.0)


def test_forecast_of_a_world_is_a_function_of_its_state():
    world = GridWorld({"scenario": "crowded_1", "seed": 3})
    world.reset(seed=3)
    forecast = ObstacleForecast(world.grid_map, world.neighbours, MotionModel.shipped(8))
    args = (world.obstacle_cells, world.previous_obstacle_cells)
    assert np.array_equal(forecast.occupancy(*args), forecast.occupancy(*args))


def test_the_forecast_channel_shows_where_an_obstacle_is_heading():
    from grid_helpers import act, scripted

    from rllib_abmapper.env.observations import FORECAST_CHANNEL

    world = scripted(
        open_map(3, 9),
        [[2, 0]],
        [[2, 1]],
        [[0, 0]],
        [[0, 8]],
        forecast_steps=3,
        forecast_model="heading",
        budget_factor=50.0,
    )
    assert world.last_observation[0].shape[1] == 6
    grid = act(world, STAY).grid  # the obstacle steps right, to (0, 1)
    r = world.config.obs_radius
    here = world.positions[0]
    col_of = lambda c: c - here[1] + r
    row = 0 - here[0] + r
    ahead = grid[0, FORECAST_CHANNEL, row, [col_of(2), col_of(3), col_of(4)]]
    assert ahead.tolist() == pytest.approx([1.0, 2 / 3, 1 / 3])
    assert grid[0, FORECAST_CHANNEL].sum() == pytest.approx(2.0)  # nothing else forecast


def test_forecast_steps_refuses_the_reference_layout_with_the_field_named():
    from rllib_abmapper.env.config import ConfigError, make_env_config

    with pytest.raises(ConfigError, match="forecast_steps needs observation: default"):
        make_env_config({"forecast_steps": 3, "observation": "reference"})
    with pytest.raises(ConfigError, match="forecast_steps"):
        make_env_config({"forecast_steps": 9})
