"""The step rules of the grid world, one scripted scenario per rule (grid_world module docstring).

Rewards: a failed move costs `move` plus the collision penalty; the off-route term is switched off
(`NO_ROUTE`) wherever a test isolates another term. A failed move leaves the agent on the first
cell of its guidance path, so its off-route term is 0 anyway.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from grid_helpers import (
    DOWN,
    DOWN_LEFT,
    DOWN_RIGHT,
    LEFT,
    NO_ROUTE,
    RIGHT,
    STAY,
    UP,
    UP_LEFT,
    UP_RIGHT,
    act,
    collisions,
    make_world,
    obstacle_pos,
    open_map,
    pos,
    scripted,
)

MOVE, STAY_COST, STATIC, DYNAMIC, AGENT, GOAL, OSC = -0.01, -0.02, -5.0, -0.25, -0.25, 30.0, -0.3
MAP_3X5 = open_map(3, 5)


def approx(values):
    return pytest.approx(values, rel=1e-5, abs=1e-6)


# ------------------------------------------------------------------------------------------------
# Static collisions


def test_move_into_wall_fails_with_static_penalty():
    world = make_world("A.a\n#..", 1)
    out = act(world, DOWN)
    assert pos(world, 0) == (0, 0)
    assert out.rewards.tolist() == approx([MOVE + STATIC])
    assert collisions(world) == (1, 0, 0)
    assert world.metrics()["collision_rate"] == 1.0


@pytest.mark.parametrize("action", [UP, LEFT, UP_LEFT, DOWN_LEFT, UP_RIGHT])
def test_move_off_the_map_edge_fails_with_static_penalty(action):
    world = make_world("A.a\n...", 1)
    out = act(world, action)
    assert pos(world, 0) == (0, 0)
    assert out.rewards.tolist() == approx([MOVE + STATIC])
    assert collisions(world) == (1, 0, 0)


def test_static_collisions_are_counted_per_event():
    world = make_world("A.a\n#..", 1)
    for _ in range(3):
        act(world, UP)
    assert collisions(world) == (3, 0, 0)


# ------------------------------------------------------------------------------------------------
# Agent-agent conflicts


def test_cell_held_at_previous_step_blocks_even_if_vacated():
    world = scripted(MAP_3X5, [[0, 0], [0, 1]], [[2, 0], [0, 4]], rewards=NO_ROUTE)
    out = act(world, RIGHT, RIGHT)  # B leaves (0, 1) in the same step A tries to enter it
    assert pos(world, 0) == (0, 0)
    assert pos(world, 1) == (0, 2)
    assert out.rewards.tolist() == approx([MOVE + AGENT, MOVE])
    assert collisions(world) == (0, 0, 1)


def test_cell_of_a_staying_agent_blocks():
    world = scripted(MAP_3X5, [[0, 0], [0, 1]], [[2, 0], [0, 4]], rewards=NO_ROUTE)
    out = act(world, RIGHT, STAY)
    assert (pos(world, 0), pos(world, 1)) == ((0, 0), (0, 1))
    assert out.rewards.tolist() == approx([MOVE + AGENT, STAY_COST])
    assert collisions(world) == (0, 0, 1)


@pytest.mark.parametrize(
    ("starts", "actions"),
    [
        ([[0, 0], [0, 2]], (RIGHT, LEFT)),  # straight, head on
        ([[0, 0], [1, 1]], (RIGHT, UP)),  # straight and straight from another side
        ([[0, 0], [1, 2]], (RIGHT, UP_LEFT)),  # straight and diagonal
    ],
)
def test_two_agents_targeting_the_same_cell_both_fail(starts, actions):
    world = scripted(MAP_3X5, starts, [[2, 0], [2, 4]], rewards=NO_ROUTE)
    out = act(world, *actions)
    assert [pos(world, 0), pos(world, 1)] == [tuple(s) for s in starts]
    assert out.rewards.tolist() == approx([MOVE + AGENT, MOVE + AGENT])
    assert collisions(world) == (0, 0, 2)
    assert world.metrics()["collision_rate"] == 1.0


def test_three_agents_targeting_the_same_cell_all_fail():
    world = scripted(MAP_3X5, [[0, 1], [1, 0], [1, 2]], [[2, 0], [2, 4], [0, 4]], rewards=NO_ROUTE)
    out = act(world, DOWN, RIGHT, LEFT)
    assert [pos(world, i) for i in range(3)] == [(0, 1), (1, 0), (1, 2)]
    assert out.rewards.tolist() == approx([MOVE + AGENT] * 3)
    assert collisions(world) == (0, 0, 3)


@pytest.mark.parametrize(
    ("starts", "actions"),
    [([[0, 0], [0, 1]], (RIGHT, LEFT)), ([[0, 0], [1, 1]], (DOWN_RIGHT, UP_LEFT))],
)
def test_swap_attempt_both_fail(starts, actions):
    world = scripted(MAP_3X5, starts, [[2, 0], [2, 4]], rewards=NO_ROUTE)
    out = act(world, *actions)
    assert [pos(world, 0), pos(world, 1)] == [tuple(s) for s in starts]
    assert out.rewards.tolist() == approx([MOVE + AGENT, MOVE + AGENT])
    assert collisions(world) == (0, 0, 2)


@pytest.mark.parametrize(
    ("starts", "actions"),
    [
        ([[0, 0], [0, 1]], (DOWN_RIGHT, DOWN_LEFT)),
        ([[0, 0], [1, 0]], (DOWN_RIGHT, UP_RIGHT)),
        ([[1, 1], [1, 2]], (UP_RIGHT, UP_LEFT)),
    ],
)
def test_diagonal_crossing_through_a_2x2_block_both_fail(starts, actions):
    world = scripted(MAP_3X5, starts, [[2, 4], [2, 0]], rewards=NO_ROUTE)
    out = act(world, *actions)
    assert [pos(world, 0), pos(world, 1)] == [tuple(s) for s in starts]
    assert out.rewards.tolist() == approx([MOVE + AGENT, MOVE + AGENT])
    assert collisions(world) == (0, 0, 2)


@pytest.mark.parametrize(
    ("starts", "actions"),
    [
        ([[0, 1], [1, 0], [1, 2]], (DOWN, RIGHT, LEFT)),  # three into (1, 1)
        ([[0, 0], [0, 1]], (DOWN_RIGHT, DOWN_LEFT)),  # crossing diagonals
    ],
)
def test_yield_mode_lets_exactly_one_contender_move_and_the_others_stay(starts, actions):
    goals = [[2, 0], [2, 4], [0, 4]][: len(starts)]
    moved = set()
    for seed in range(20):
        world = scripted(
            MAP_3X5, starts, goals, rewards=NO_ROUTE, agent_conflicts="yield", seed=seed
        )
        out = act(world, *actions)
        went = [i for i in range(len(starts)) if pos(world, i) != tuple(starts[i])]
        assert len(went) == 1
        stayed = [i for i in range(len(starts)) if i not in went]
        assert out.rewards[went].tolist() == approx([MOVE])
        assert out.rewards[stayed].tolist() == approx([STAY_COST] * len(stayed))
        assert collisions(world) == (0, 0, 0)
        moved.update(went)
    assert moved == set(range(len(starts)))  # the priority is random, not by index


def test_yield_mode_keeps_moves_into_held_cells_failures():
    world = scripted(
        MAP_3X5, [[0, 0], [0, 1]], [[2, 0], [2, 4]], rewards=NO_ROUTE, agent_conflicts="yield"
    )
    out = act(world, RIGHT, STAY)  # into a cell an agent holds: no contest to settle
    assert pos(world, 0) == (0, 0)
    assert out.rewards[0] == approx(MOVE + AGENT)
    assert collisions(world) == (0, 0, 1)


def test_parallel_diagonals_and_neighbouring_moves_do_not_conflict():
    world = scripted(MAP_3X5, [[0, 0], [0, 1]], [[2, 4], [2, 0]], rewards=NO_ROUTE)
    out = act(world, DOWN_RIGHT, DOWN_RIGHT)  # both along the main diagonal, side by side
    assert (pos(world, 0), pos(world, 1)) == ((1, 1), (1, 2))
    assert out.rewards.tolist() == approx([MOVE, MOVE])
    out = act(world, DOWN, DOWN)  # into the cells diagonal to each other's old cell
    assert (pos(world, 0), pos(world, 1)) == ((2, 1), (2, 2))
    assert collisions(world) == (0, 0, 0)


# ------------------------------------------------------------------------------------------------
# Agent-obstacle conflicts (obstacles move first)


def test_cell_a_dynamic_obstacle_held_blocks_even_if_vacated():
    world = scripted(MAP_3X5, [[0, 0]], [[2, 4]], [[0, 1]], [[0, 4]], rewards=NO_ROUTE)
    out = act(world, RIGHT)
    assert obstacle_pos(world) == (0, 2)
    assert pos(world, 0) == (0, 0)
    assert out.rewards.tolist() == approx([MOVE + DYNAMIC])
    assert collisions(world) == (0, 1, 0)


def test_cell_a_dynamic_obstacle_enters_blocks():
    world = scripted(MAP_3X5, [[1, 1]], [[2, 4]], [[0, 2]], [[0, 0]], rewards=NO_ROUTE)
    out = act(world, UP)
    assert obstacle_pos(world) == (0, 1)
    assert pos(world, 0) == (1, 1)
    assert out.rewards.tolist() == approx([MOVE + DYNAMIC])
    assert collisions(world) == (0, 1, 0)


def test_crossing_a_dynamic_obstacles_diagonal_move_fails():
    world = scripted(MAP_3X5, [[0, 0]], [[2, 4]], [[0, 1]], [[1, 0]], rewards=NO_ROUTE)
    out = act(world, DOWN_RIGHT)
    assert obstacle_pos(world) == (1, 0)
    assert pos(world, 0) == (0, 0)
    assert out.rewards.tolist() == approx([MOVE + DYNAMIC])
    assert collisions(world) == (0, 1, 0)


def test_moving_next_to_a_dynamic_obstacle_is_fine():
    world = scripted(MAP_3X5, [[2, 0]], [[2, 4]], [[0, 0]], [[0, 4]], rewards=NO_ROUTE)
    out = act(world, UP_RIGHT)
    assert obstacle_pos(world) == (0, 1)
    assert pos(world, 0) == (1, 1)
    assert out.rewards.tolist() == approx([MOVE])
    assert collisions(world) == (0, 0, 0)


# ------------------------------------------------------------------------------------------------
# Diagonal moves past static corners (diagonal_corners)

# Two walls touching at a corner between the agent (1, 1) and its goal (2, 2); the long way round
# runs along the right edge.
SQUEEZE = "....\n.A#.\n.#a.\n...."
# One wall beside the diagonal from (1, 1) to (2, 2).
CORNER = "....\n.A#.\n..a.\n...."


@pytest.mark.parametrize("map_ascii", [SQUEEZE, CORNER])
def test_cut_lets_a_diagonal_pass_static_corners(map_ascii):
    world = make_world(map_ascii, 1, rewards=NO_ROUTE)
    assert world.initial_distance.tolist() == [1]
    out = act(world, DOWN_RIGHT)
    assert pos(world, 0) == (2, 2)
    assert out.rewards.tolist() == approx([MOVE + GOAL])
    assert collisions(world) == (0, 0, 0)


@pytest.mark.parametrize(("map_ascii", "detour"), [(SQUEEZE, 6), (CORNER, 2)])
def test_forbid_makes_a_diagonal_past_a_static_corner_a_static_collision(map_ascii, detour):
    world = make_world(map_ascii, 1, rewards=NO_ROUTE, diagonal_corners="forbid")
    assert world.initial_distance.tolist() == [detour]  # the route goes round the corner
    out = act(world, DOWN_RIGHT)
    assert pos(world, 0) == (1, 1)
    assert out.rewards.tolist() == approx([MOVE + STATIC])
    assert collisions(world) == (1, 0, 0)
    assert world.neighbours[1 * 4 + 1, DOWN_RIGHT] == -1


def test_forbid_keeps_diagonals_with_both_side_cells_free():
    world = make_world("A..\n...\n..a", 1, diagonal_corners="forbid")
    assert world.initial_distance.tolist() == [2]  # (0, 0) -> (2, 2): two diagonal steps
    act(world, DOWN_RIGHT)
    assert pos(world, 0) == (1, 1) and collisions(world) == (0, 0, 0)


def test_forbid_applies_to_dynamic_obstacles():
    # The obstacle at (1, 1) heads for (2, 2) past the squeeze: one diagonal step with `cut`,
    # never a corner-cutting move with `forbid`.
    moves = {}
    for corners in ("cut", "forbid"):
        world = scripted(
            SQUEEZE.replace("A", ".").replace("a", "."),
            [[0, 0]],
            [[3, 0]],
            [[1, 1]],
            [[2, 2]],
            diagonal_corners=corners,
            budget_factor=100.0,
        )
        cells = [int(world.obstacle_cells[0])]
        for _ in range(6):
            act(world, STAY)
            cells.append(int(world.obstacle_cells[0]))
        moves[corners] = world.grid_map.corner_cells(np.array(cells[:-1]), np.array(cells[1:]))
        assert 2 * 4 + 2 in cells  # it gets there either way
    assert moves["cut"][0] == 2
    assert not moves["forbid"].any()


# ------------------------------------------------------------------------------------------------
# Action costs, goal, oscillation, off-route, scale


def test_successful_move_costs_move_and_stay_costs_stay():
    world = make_world("A...a", 1)  # with the default off-route lambda: moves along the path
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE])
    assert act(world, STAY).rewards.tolist() == approx([STAY_COST])
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE])
    assert pos(world, 0) == (0, 2)
    assert world.metrics()["collision_rate"] == 0.0


def test_goal_reward_on_arrival_then_frozen():
    world = scripted(MAP_3X5, [[1, 2], [2, 0]], [[0, 2], [2, 4]], rewards=NO_ROUTE)
    out = act(world, UP, STAY)
    assert out.rewards.tolist() == approx([MOVE + GOAL, STAY_COST])
    assert out.reached.tolist() == [True, False]
    assert world.active.tolist() == [False, True]
    assert world.metrics()["success_rate"] == 0.5
    for action in (DOWN, LEFT, RIGHT, DOWN_RIGHT, STAY):
        out = act(world, action, STAY)
        assert pos(world, 0) == (0, 2)
        assert out.rewards[0] == 0.0
        assert out.reached.tolist() == [False, False]
        assert not out.terminated and not out.truncated
    assert collisions(world) == (0, 0, 0)
    assert world.metrics()["extra_time"] == 0.0


def test_finished_agent_blocks_agents_in_block_mode():
    world = scripted(MAP_3X5, [[1, 2], [1, 3]], [[0, 2], [2, 4]], rewards=NO_ROUTE)
    act(world, UP, STAY)
    out = act(world, STAY, UP_LEFT)  # into the finished agent's cell
    assert pos(world, 1) == (1, 3)
    assert out.rewards.tolist() == approx([0.0, MOVE + AGENT])
    assert collisions(world) == (0, 0, 1)


def test_finished_agent_vanishes_in_vanish_mode():
    world = scripted(
        MAP_3X5, [[1, 2], [1, 3]], [[0, 2], [2, 4]], rewards=NO_ROUTE, finished_agents="vanish"
    )
    act(world, UP, STAY)
    out = act(world, STAY, UP_LEFT)
    assert pos(world, 1) == pos(world, 0) == (0, 2)
    assert out.rewards.tolist() == approx([0.0, MOVE])
    assert collisions(world) == (0, 0, 0)


@pytest.mark.parametrize("mode", ["block", "vanish"])
def test_finished_agent_and_dynamic_obstacles(mode):
    # The obstacle walks along row 0 toward (0, 4); agent 0 arrives at (0, 2) in step 1.
    world = scripted(
        MAP_3X5,
        [[1, 2], [2, 0]],
        [[0, 2], [2, 4]],
        [[0, 0]],
        [[0, 4]],
        finished_agents=mode,
        blind_obstacle_fraction=0.0,
    )
    act(world, UP, STAY)
    assert obstacle_pos(world) == (0, 1)
    assert world.active.tolist() == [False, True]
    act(world, STAY, STAY)
    if mode == "block":
        assert obstacle_pos(world) != (0, 2)
    else:
        assert obstacle_pos(world) == (0, 2)


def test_oscillation_penalty_when_moving_back_to_the_cell_of_two_steps_ago():
    world = make_world("A...a", 1, rewards=NO_ROUTE)
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE])
    assert act(world, LEFT).rewards.tolist() == approx([MOVE + OSC])
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE + OSC])
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE])


def test_no_oscillation_penalty_for_staying_or_a_pause_in_between():
    world = make_world("A...a", 1, rewards=NO_ROUTE)
    assert act(world, STAY).rewards.tolist() == approx([STAY_COST])
    assert act(world, STAY).rewards.tolist() == approx([STAY_COST])
    act(world, RIGHT)
    act(world, STAY)
    # Back to (0, 0), but the cell of two steps ago is (0, 1): no penalty.
    assert act(world, LEFT).rewards.tolist() == approx([MOVE])


def test_no_oscillation_penalty_for_a_failed_move():
    world = make_world("A...a\n#....", 1, rewards=NO_ROUTE)
    act(world, RIGHT)
    act(world, DOWN_LEFT)  # into the wall at (1, 0): stays on (0, 1)
    assert pos(world, 0) == (0, 1)
    # (0, 1) is also the cell of two steps ago, but staying put after a failure is no move back.
    assert act(world, STAY).rewards.tolist() == approx([STAY_COST])


def test_oscillation_penalty_does_not_depend_on_trail_length():
    world = make_world("A...a", 1, rewards=NO_ROUTE, trail_length=0)
    act(world, RIGHT)
    assert act(world, LEFT).rewards.tolist() == approx([MOVE + OSC])


def test_oscillation_penalty_with_trail_length_1():
    world = make_world("A...a", 1, rewards=NO_ROUTE, trail_length=1)
    act(world, RIGHT)
    assert act(world, LEFT).rewards.tolist() == approx([MOVE + OSC])


def test_off_route_penalty_is_lambda_times_distance_to_the_previous_path():
    lam = 0.5
    world = scripted(open_map(5, 5), [[2, 0]], [[2, 4]], rewards={"off_route_lambda": lam})
    # Guidance path: (2,0) (2,1) (2,2) (2,3) (2,4). (1, 1) is 1 from (2, 1).
    assert act(world, UP_RIGHT).rewards.tolist() == approx([MOVE - lam * 1.0])

    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards={"off_route_lambda": lam})
    # (1, 0) is sqrt(2) from the nearest path cell (2, 1).
    assert act(world, UP_LEFT).rewards.tolist() == approx([MOVE - lam * math.sqrt(2.0)])

    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards={"off_route_lambda": lam})
    # Backwards along the row: (2, 0) is 1 from (2, 1); the path does not extend behind.
    assert act(world, LEFT).rewards.tolist() == approx([MOVE - lam * 1.0])


def test_off_route_uses_the_default_lambda_and_the_path_of_the_last_step():
    world = scripted(open_map(5, 5), [[2, 0]], [[2, 4]])
    assert act(world, UP).rewards.tolist() == approx([MOVE - 0.3])
    # The path is re-planned from (1, 0): its next cell is the one neighbour of the window's
    # centre marked in the guidance channel; moving there is free of the term again.
    out = act(world, STAY)
    r = world.config.obs_radius
    marked = np.argwhere(out.grid[0, 3, r - 1 : r + 2, r - 1 : r + 2] > 0) - 1
    nxt = [tuple(d) for d in marked.tolist() if d != [0, 0]]
    assert len(nxt) == 1
    step = {(0, 1): RIGHT, (1, 1): DOWN_RIGHT, (-1, 1): UP_RIGHT}[nxt[0]]
    assert act(world, step).rewards.tolist() == approx([MOVE])


def test_reward_scale_multiplies_every_term():
    def episode(scale):
        world = scripted(
            "....#\n.....\n.....",
            [[0, 0], [0, 3], [2, 0]],
            [[0, 1], [2, 3], [2, 4]],
            [[1, 4]],
            [[1, 3]],
            rewards={"scale": scale, "off_route_lambda": 0.4},
        )
        rows = [
            act(world, STAY, RIGHT, UP_RIGHT).rewards,  # stay / wall / off-route move
            act(world, RIGHT, DOWN, DOWN_RIGHT).rewards,  # goal / into the obstacle / move
            act(world, STAY, DOWN, UP_LEFT).rewards,  # frozen / obstacle / oscillation, off-route
        ]
        return np.stack(rows)

    base, scaled = episode(1.0), episode(2.5)
    assert np.count_nonzero(base) >= 8
    np.testing.assert_allclose(scaled, 2.5 * base, rtol=1e-5)
    assert base[1, 0] == pytest.approx(MOVE + GOAL)
    assert base[0, 1] == pytest.approx(MOVE + STATIC)
    assert base[1, 1] == pytest.approx(MOVE + DYNAMIC)
    assert base[2, 2] == pytest.approx(MOVE + OSC - 0.4 * math.sqrt(2.0))


# ------------------------------------------------------------------------------------------------
# Budgets and the end of an episode


def test_budget_is_ceil_of_factor_times_initial_shortest_path():
    world = scripted(
        open_map(4, 6), [[0, 0], [3, 0], [1, 1]], [[0, 3], [3, 1], [3, 5]], budget_factor=1.5
    )
    # 8-connected shortest paths: 3, 1 and max(2, 4) = 4 moves.
    assert world.initial_distance.tolist() == [3, 1, 4]
    assert world.budget.tolist() == [math.ceil(4.5), math.ceil(1.5), 6]
    assert world.max_steps == 6


def test_agent_times_out_after_its_budget_and_episode_truncates():
    world = scripted(open_map(3, 5), [[0, 0], [2, 0]], [[0, 3], [2, 1]], budget_factor=1.5)
    assert world.budget.tolist() == [5, 2]
    out = act(world, STAY, STAY)
    assert not out.timed_out.any()
    out = act(world, STAY, STAY)
    assert out.timed_out.tolist() == [False, True]
    assert out.rewards.tolist() == approx([STAY_COST, STAY_COST])  # its last step still counts
    assert world.active.tolist() == [True, False]
    for t in (3, 4):
        out = act(world, STAY, RIGHT)
        assert out.rewards[1] == 0.0
        assert pos(world, 1) == (2, 0)  # frozen where it timed out
        assert not out.terminated and not out.truncated, t
    out = act(world, STAY, STAY)
    assert out.timed_out.tolist() == [True, False]
    assert out.truncated and not out.terminated
    assert world.metrics()["success_rate"] == 0.0
    assert world.metrics()["episode_length"] == 5
    with pytest.raises(RuntimeError):
        act(world, STAY, STAY)


def test_timed_out_agent_blocks_in_block_mode():
    world = scripted(
        open_map(3, 5), [[0, 0], [2, 0]], [[0, 4], [2, 1]], budget_factor=1.0, rewards=NO_ROUTE
    )
    out = act(world, STAY, STAY)
    assert out.timed_out.tolist() == [False, True]
    out = act(world, DOWN, STAY)
    out = act(world, DOWN, STAY)  # into the timed-out agent at (2, 0)
    assert pos(world, 0) == (1, 0)
    assert out.rewards.tolist() == approx([MOVE + AGENT, 0.0])


def test_arrival_on_the_last_budget_step_counts_as_reached():
    world = scripted(open_map(1, 4), [[0, 0], [0, 3]], [[0, 1], [0, 2]], budget_factor=1.0)
    out = act(world, RIGHT, STAY)
    assert out.reached.tolist() == [True, False]
    assert out.timed_out.tolist() == [False, True]
    assert out.truncated and not out.terminated


def test_terminates_when_more_than_done_fraction_arrived():
    goals = [[0, 1], [1, 1], [2, 4]]
    world = scripted(MAP_3X5, [[0, 0], [1, 0], [2, 0]], goals, done_fraction=0.5)
    out = act(world, RIGHT, STAY, STAY)  # 1 of 3 arrived: not more than half
    assert not out.terminated and not out.truncated
    out = act(world, STAY, RIGHT, STAY)  # 2 of 3
    assert out.terminated and not out.truncated
    assert world.active.tolist() == [False, False, True]
    with pytest.raises(RuntimeError, match="reset"):
        act(world, STAY, STAY, STAY)


def test_done_fraction_is_a_strict_bound():
    world = scripted(MAP_3X5, [[0, 0], [2, 0]], [[0, 1], [2, 1]], done_fraction=0.5)
    out = act(world, RIGHT, STAY)  # exactly half: not more than half
    assert not out.terminated and not out.truncated
    out = act(world, STAY, RIGHT)
    assert out.terminated and not out.truncated


def test_default_done_fraction_needs_every_agent_of_a_small_team():
    world = scripted(MAP_3X5, [[0, 0], [2, 0]], [[0, 1], [2, 1]])
    assert not act(world, RIGHT, STAY).terminated
    out = act(world, STAY, RIGHT)
    assert out.terminated and not out.truncated
    assert world.metrics()["success_rate"] == 1.0


def test_single_agent_arrival_terminates():
    world = make_world("A.a", 1)
    act(world, RIGHT)
    out = act(world, RIGHT)
    assert out.terminated and not out.truncated


def test_truncated_when_all_finished_some_timed_out():
    world = scripted(open_map(1, 5), [[0, 0], [0, 4]], [[0, 1], [0, 2]], budget_factor=1.0)
    out = act(world, RIGHT, STAY)
    assert out.reached.tolist() == [True, False]
    assert not out.terminated and not out.truncated
    out = act(world, STAY, STAY)
    assert out.timed_out.tolist() == [False, True]
    assert out.truncated and not out.terminated


def test_all_arrived_with_done_fraction_one_is_terminated():
    world = make_world("Aa.", 1, done_fraction=1.0)
    out = act(world, RIGHT)
    assert out.reached.tolist() == [True]
    assert out.terminated and not out.truncated


def test_episode_never_ends_on_a_collision():
    world = scripted(MAP_3X5, [[0, 0], [0, 1]], [[2, 4], [2, 3]], [[1, 0]], [[1, 4]])
    for _ in range(4):
        out = act(world, UP, LEFT)  # wall and agent collisions every step
        assert not out.terminated and not out.truncated
    assert collisions(world)[0] >= 4 and collisions(world)[2] >= 4


def test_step_after_the_end_raises_until_reset():
    world = make_world("Aa", 1)
    assert act(world, RIGHT).terminated
    with pytest.raises(RuntimeError):
        act(world, STAY)
    world.reset()
    assert pos(world, 0) == (0, 0)
    assert act(world, STAY).rewards.tolist() == approx([STAY_COST])


# ------------------------------------------------------------------------------------------------
# 4-connected mode


def test_four_connected_has_five_actions_and_rejects_diagonals():
    world = scripted(open_map(3, 4), [[0, 0]], [[2, 3]], connectivity=4)
    assert world.num_actions == 5
    assert world.initial_distance.tolist() == [5]  # Manhattan on an open map
    assert world.budget.tolist() == [20]
    with pytest.raises(ValueError, match="actions"):
        act(world, UP_RIGHT)
    act(world, DOWN)
    act(world, RIGHT)
    assert pos(world, 0) == (1, 1)


def test_eight_connected_has_nine_actions():
    world = make_world("A.a", 1)
    assert world.num_actions == 9
    with pytest.raises(ValueError, match="actions"):
        act(world, 9)


def test_progress_term_pays_distance_gained_and_charges_distance_lost():
    rewards = {"off_route_lambda": 0.0, "progress": 0.2}
    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards=rewards)
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE + 0.2])  # 3 -> 2 cells to go
    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards=rewards)
    assert act(world, LEFT).rewards.tolist() == approx([MOVE - 0.2])  # 3 -> 4
    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards=rewards)
    assert act(world, UP).rewards.tolist() == approx([MOVE])  # 8-connected: still 3 to go
    # Off by default (the paper has no such term).
    world = scripted(open_map(5, 5), [[2, 1]], [[2, 4]], rewards={"off_route_lambda": 0.0})
    assert act(world, RIGHT).rewards.tolist() == approx([MOVE])
