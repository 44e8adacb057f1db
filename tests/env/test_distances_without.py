"""`DistanceOracle.distances_without`: distances with extra cells blocked, and a blocked goal."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.distance_fields import UNREACHABLE
from rllib_abmapper.env.grid_world import GridWorld

WORLD = GridWorld({"scenario": "crowded_1", "map_seed": 3})
ORACLE, TABLE, FREE = WORLD.oracle, WORLD.neighbours, WORLD.grid_map.free_cells.tolist()


def _walls(cells):
    walls = np.zeros(WORLD.grid_map.num_cells, dtype=bool)
    walls[cells] = True
    return walls


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(FREE), st.lists(st.sampled_from(FREE), max_size=60), st.booleans())
def test_distances_are_the_shortest_way_around_the_walls(goal, wall_cells, goal_walled):
    walls = _walls(wall_cells)
    walls[goal] = goal_walled  # open goals: the same table whether something stands on it or not
    (around,) = ORACLE.distances_without([goal], walls, open_goals=True)
    free = ORACLE.dist[ORACLE.slots([goal])[0]]
    reached = np.flatnonzero(around < UNREACHABLE)
    assert around[goal] == 0 and not walls[np.setdiff1d(reached, [goal])].any()
    assert (around[reached] >= free[reached]).all()  # walls never make a way shorter
    # Every reached cell but the goal has a move onto a cell one step closer (a true BFS).
    steps = TABLE[reached, 1:]
    closer = np.where(steps >= 0, around[np.maximum(steps, 0)], UNREACHABLE).min(1)
    np.testing.assert_array_equal(closer[reached != goal], around[reached][reached != goal] - 1)


def test_an_obstacle_on_the_goal_cuts_it_off_unless_goals_are_open():
    goal, other = FREE[100], FREE[300]
    walls = _walls([goal])
    shut = ORACLE.distances_without([goal, other], walls)
    opened = ORACLE.distances_without([goal, other], walls, open_goals=True)
    plain = ORACLE.dist[ORACLE.slots([goal, other])]
    # Default (finished agents' replans): the goal is reached from nowhere.
    assert (np.delete(shut[0], goal) == UNREACHABLE).all()
    # Open: its own table is the one without the wall (nothing else walled here) ...
    np.testing.assert_array_equal(opened[0], plain[0])
    # ... while the occupied goal still walls the other goal's routes, open or not.
    np.testing.assert_array_equal(opened[1], shut[1])
    assert shut[1][goal] == UNREACHABLE and plain[1][goal] < UNREACHABLE
    # The tables' distances are these distances.
    np.testing.assert_array_equal(ORACLE.tables_without([goal, other], walls)[0], shut)
