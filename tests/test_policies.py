"""The policies package: old import paths and pickles, the world's public views, one yield rule."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from grid_helpers import DOWN, RIGHT, make_world, open_map
from hypothesis import given, settings
from hypothesis import strategies as st

import rllib_abmapper.checkpoint_policy as old_checkpoint
import rllib_abmapper.lra_star_policy as old_lra_star
from rllib_abmapper import evaluation, policies
from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import crossed, crossing_keys, yield_moves
from rllib_abmapper.policies import checkpoint, lra_star


def test_old_import_paths_name_the_moved_objects():
    assert old_lra_star.LRAStarPolicy is lra_star.LRAStarPolicy
    for name in ("CheckpointPolicy", "MODULE_ID", "find_module_dir", "choose_actions"):
        assert getattr(old_checkpoint, name) is getattr(checkpoint, name)
    for name in ("Policy", "BatchPolicy", "RandomPolicy", "episode_generators"):
        assert getattr(evaluation, name) is getattr(policies, name)


def test_a_policy_pickled_under_the_old_module_path_loads_and_acts_the_same():
    world = GridWorld({"scenario": "crowded_1", "seed": 0})
    world.reset(seed=4)
    policy = lra_star.LRAStarPolicy(seed=7)
    world.step(policy.act(world))
    # Protocol 0 writes the class path as text, so it can be put back to the pre-move path.
    data = pickle.dumps(policy, protocol=0)
    assert b"rllib_abmapper.policies.lra_star" in data
    data = data.replace(b"rllib_abmapper.policies.lra_star", b"rllib_abmapper.lra_star_policy")
    copy = pickle.loads(data)
    assert type(copy) is lra_star.LRAStarPolicy
    for _ in range(3):
        assert not world.episode_over
        expected = policy.act(world)
        np.testing.assert_array_equal(copy.act(world), expected)
        world.step(expected)


def test_world_views_follow_the_agents_and_obstacles_and_are_read_only():
    world = make_world(open_map(5, 6), 3, 2, trail_length=2)
    width = world.grid_map.width
    rows, cols = world.positions.T
    np.testing.assert_array_equal(world.cells, rows * width + cols)
    np.testing.assert_array_equal(world.previous_cells, world.cells)  # step 0: the starts
    np.testing.assert_array_equal(world.route_distance(world.cells), world.initial_distance)
    assert world.obstacle_trail.shape == (2, 2)
    before, obstacles_before = world.cells.copy(), world.obstacle_cells.copy()
    world.step(np.array([DOWN, RIGHT, DOWN]))
    np.testing.assert_array_equal(world.previous_cells, before)
    np.testing.assert_array_equal(world.previous_obstacle_cells, obstacles_before)
    np.testing.assert_array_equal(world.obstacle_trail[0], obstacles_before)
    orow, ocol = world.obstacle_positions.T
    np.testing.assert_array_equal(world.obstacle_cells, orow * width + ocol)
    assert world.neighbours is world.grid_map.neighbours(world.config.connectivity)
    for view in (world.cells, world.previous_cells, world.obstacle_cells, world.neighbours):
        with pytest.raises(ValueError, match="read-only"):
            view[0] = 0


def test_obstacle_views_without_drawn_trails():
    world = make_world(open_map(4, 4), 1, 1, trail_length=0)
    assert world.obstacle_trail.shape == (0, 1)
    before = world.obstacle_cells.copy()
    world.step(np.array([0]))
    # LRA* predicts an obstacle's next cell from its last move, drawn or not.
    np.testing.assert_array_equal(world.previous_obstacle_cells, before)


@st.composite
def units_on_a_map(draw):
    """A small map with obstacles, units on distinct free cells, actions and priorities."""
    height, width = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    walls = np.array(
        draw(st.lists(st.booleans(), min_size=height * width, max_size=height * width))
    )
    free = np.flatnonzero(~walls)
    if free.size == 0:
        walls[0], free = False, np.array([0])
    count = draw(st.integers(1, free.size))
    cells = np.array(draw(st.permutations(free.tolist()))[:count], dtype=np.int64)
    actions = np.array(draw(st.lists(st.integers(0, 8), min_size=count, max_size=count)))
    acting = np.array(draw(st.lists(st.booleans(), min_size=count, max_size=count)))
    priority = np.array(draw(st.permutations(range(count))), dtype=np.float64)
    return GridMap(walls.reshape(height, width)), cells, actions, acting, priority


@settings(max_examples=300, deadline=None)
@given(units_on_a_map())
def test_yield_moves_leaves_movers_without_conflicts_and_stops_only_contenders(case):
    grid_map, cells, actions, acting, priority = case
    neighbours = grid_map.neighbours(8)
    out = yield_moves(cells, actions, neighbours, priority, grid_map, acting)
    target = neighbours[cells, actions]
    wants = acting & (actions != 0) & (target >= 0)
    # Only units that wanted to move are stopped, and a stop is a stay.
    assert ((out == actions) | (wants & (out == 0))).all()
    moving = wants & (out != 0)
    goes_to = target[moving]
    assert len(set(goes_to.tolist())) == goes_to.size  # no two movers enter one cell
    keys = crossing_keys(cells[moving], goes_to, grid_map)
    assert not crossed(keys, keys, grid_map.num_cells).any()  # no crossing diagonals
    # A mover that contends with no other mover is never stopped.
    all_keys = np.where(wants, crossing_keys(cells, np.maximum(target, 0), grid_map), -1)
    shared = np.array(
        [wants[i] and (target[wants] == target[i]).sum() > 1 for i in range(len(out))]
    )
    alone = wants & ~shared & ~crossed(all_keys, all_keys, grid_map.num_cells)
    assert (out[alone] == actions[alone]).all()
