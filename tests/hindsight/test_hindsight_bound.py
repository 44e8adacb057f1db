"""The single-agent hindsight bound: a path exactly when one exists, against recorded obstacles."""

from __future__ import annotations

import numpy as np
from grid_helpers import scripted
from hindsight_helpers import earliest_arrival, flat, grid, record, small_records
from hypothesis import given, settings

from rllib_abmapper.hindsight.bound import hindsight_bound
from rllib_abmapper.hindsight.recording import record_episode
from rllib_abmapper.hindsight.space_time import SpaceTimeMoves
from rllib_abmapper.policies.lra_star import LRAStarPolicy

# A corridor crossed by a side passage at column 2, where the obstacle walks.
CROSSING = """
##.##
.....
##.##
"""


def _crossing_record(budget: int, obstacle_path: list[tuple[int, int]], connectivity: int = 4):
    gm = grid(CROSSING)
    walk = flat(gm, obstacle_path + obstacle_path[-1:] * (budget + 1 - len(obstacle_path)))
    rec = record(gm, flat(gm, [(1, 0)]), flat(gm, [(1, 4)]), [budget], walk[:, None])
    return rec, SpaceTimeMoves(gm, gm.neighbours(connectivity))


def test_agent_waits_for_an_obstacle_to_pass():
    # The obstacle comes down the side passage and holds (1, 2) at step 1, so the agent cannot
    # enter it at step 2 (held the step before): it arrives one step late, at 5 instead of 4.
    rec, moves = _crossing_record(5, [(0, 2), (1, 2), (2, 2)])
    result = hindsight_bound(rec, moves)
    assert result.arrival.tolist() == [5] and result.success_rate == 1.0
    # Without the one step of slack the same agent cannot make it.
    rec, moves = _crossing_record(4, [(0, 2), (1, 2), (2, 2)])
    assert hindsight_bound(rec, moves).reached.tolist() == [False]


def test_corridor_blocked_for_the_whole_budget():
    rec, moves = _crossing_record(12, [(0, 2), (1, 2)])  # then it stands in the corridor
    assert hindsight_bound(rec, moves).reached.tolist() == [False]
    # The same obstacle leaving at step 8 lets the agent into (1, 2) at step 9 (held neither
    # then nor at the step before), so it arrives at 11.
    path = [(0, 2)] + [(1, 2)] * 7 + [(2, 2)]
    rec, moves = _crossing_record(12, path)
    assert hindsight_bound(rec, moves).arrival.tolist() == [11]
    rec, moves = _crossing_record(10, path)
    assert hindsight_bound(rec, moves).reached.tolist() == [False]


def test_no_crossing_an_obstacles_diagonal():
    # On an open 2 x 3 map the agent's only 1-step move to its goal crosses the obstacle's.
    gm = grid("...\n...")
    obstacle = flat(gm, [(1, 0), (0, 1)])  # up-right
    rec = record(gm, flat(gm, [(0, 0)]), flat(gm, [(1, 1)]), [1], obstacle[:, None])
    moves = SpaceTimeMoves(gm, gm.neighbours(8))
    assert hindsight_bound(rec, moves).reached.tolist() == [False]
    rec = record(gm, flat(gm, [(0, 0)]), flat(gm, [(1, 1)]), [2], np.append(obstacle, 1)[:, None])
    assert hindsight_bound(rec, moves).arrival.tolist() == [2]


@settings(max_examples=150, deadline=None)
@given(small_records())
def test_bound_finds_a_path_exactly_when_one_exists(case):
    gm, neighbours, rec = case
    result = hindsight_bound(rec, SpaceTimeMoves(gm, neighbours))
    expected = [
        earliest_arrival(gm, neighbours, rec.obstacle_cells, s, g, b)
        for s, g, b in zip(
            rec.starts.tolist(), rec.goals.tolist(), rec.budgets.tolist(), strict=True
        )
    ]
    assert result.arrival.tolist() == expected


def test_every_agent_the_policy_brings_home_is_within_the_bound():
    # A real episode of LRA*: its own trajectories are plans the bound must find.
    world = scripted(
        "......\n.##.#.\n......",
        starts=[(0, 0), (2, 0), (0, 5)],
        goals=[(2, 5), (0, 4), (2, 1)],
        obstacles=[(1, 3), (0, 2)],
        obstacle_goals=[(1, 0), (2, 4)],
    )
    rec = record_episode(world, LRAStarPolicy(), seed=3)
    assert rec.obstacle_cells.shape == (int(rec.budgets.max()) + 1, 2)
    result = hindsight_bound(rec, SpaceTimeMoves(world.grid_map, world.neighbours))
    lra_home = rec.arrival >= 0
    assert lra_home.any()
    assert (result.reached | ~lra_home).all()
    assert (result.arrival[lra_home] <= rec.arrival[lra_home]).all()
