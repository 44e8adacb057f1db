"""Dynamic obstacles (dynamic_obstacles module docstring): LRA* walkers to random goals."""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import STAY, act, make_world, obstacle_pos, open_map, rc, scripted

from rllib_abmapper.env.config import make_env_config
from rllib_abmapper.env.grid_world import GridWorld

LONG = {"budget_factor": 100.0}


def chebyshev(a, b):
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]))


def agent_cells(world, which=None):
    rows, cols = world.positions.T
    flat = rows * world.grid_map.width + cols
    return set((flat if which is None else flat[which]).tolist())


def stay(world, steps):
    for _ in range(steps):
        act(world, *([STAY] * world.num_agents))


def test_obstacle_follows_a_shortest_path_to_its_goal():
    world = scripted(open_map(5, 7), [[4, 0]], [[4, 1]], [[0, 0]], [[2, 6]], **LONG)
    goal = int(world.obstacles.goal[0])
    assert rc(world, goal) == (2, 6)
    dist = world.oracle.distance(goal)
    here = obstacle_pos(world)
    assert dist[here[0] * 7 + here[1]] == 6
    for left in range(5, -1, -1):
        stay(world, 1)
        new = obstacle_pos(world)
        assert chebyshev(here, new) == 1
        assert dist[new[0] * 7 + new[1]] == left
        here = new
    assert here == (2, 6)


def test_four_connected_obstacles_move_four_connected():
    world = scripted(open_map(4, 4), [[3, 0]], [[3, 1]], [[0, 0]], [[2, 3]], connectivity=4, **LONG)
    here = obstacle_pos(world)
    for _ in range(5):
        stay(world, 1)
        new = obstacle_pos(world)
        assert abs(new[0] - here[0]) + abs(new[1] - here[1]) == 1
        here = new
    assert here == (2, 3)


def test_obstacle_waits_one_step_on_arrival_and_draws_a_new_goal():
    world = scripted(open_map(5, 7), [[4, 0]], [[4, 1]], [[2, 4]], [[2, 6]], **LONG)
    stay(world, 2)
    assert obstacle_pos(world) == (2, 6)
    stay(world, 1)  # arrival: a new goal, and it waits this step
    assert obstacle_pos(world) == (2, 6)
    new_goal = int(world.obstacles.goal[0])
    assert rc(world, new_goal) != (2, 6)
    assert not world.grid_map.obstacles.ravel()[new_goal]
    assert new_goal not in world.goals
    dist = world.oracle.distance(new_goal)
    before = dist[2 * 7 + 6]
    stay(world, 1)
    r, c = obstacle_pos(world)
    assert dist[r * 7 + c] == before - 1


def test_obstacles_keep_drawing_goals_over_a_long_run():
    world = make_world(open_map(6, 6), 2, 3, seed=3, **LONG)
    goals_seen = {int(g) for g in world.obstacles.goal}
    for _ in range(120):
        stay(world, 1)
        goals_seen.update(int(g) for g in world.obstacles.goal)
    assert len(goals_seen) >= 10


def test_obstacles_never_enter_a_cell_held_by_a_unit_at_the_previous_step():
    world = make_world(open_map(7, 7), 6, 14, seed=1, **LONG)
    rng = np.random.default_rng(0)
    for episode in range(3):
        world.reset(seed=episode)
        for _ in range(80):
            agents_before = agent_cells(world)  # block mode: every agent holds a cell
            obst_before = world.obstacles.pos.copy()
            world.step(rng.integers(0, world.num_actions, world.num_agents))
            for k, (old, new) in enumerate(zip(obst_before, world.obstacles.pos, strict=True)):
                if old == new:
                    continue
                assert chebyshev(rc(world, old), rc(world, new)) == 1
                assert int(new) not in agents_before, (episode, k)
                assert int(new) not in set(obst_before.tolist()), (episode, k)
            assert len(set(world.obstacles.pos.tolist())) == world.obstacles.count


@pytest.mark.parametrize("mode", ["block", "vanish"])
def test_obstacles_never_step_onto_active_agents(mode):
    world = make_world(open_map(6, 6), 8, 10, seed=2, finished_agents=mode, **LONG)
    rng = np.random.default_rng(1)
    for _ in range(150):
        world.step(rng.integers(0, world.num_actions, world.num_agents))
        if world.episode_over:
            world.reset()
        active_cells = agent_cells(world, world.active)
        assert not active_cells & set(world.obstacles.pos.tolist())


def test_blind_obstacle_waits_behind_an_agent_then_goes_around():
    patience = 3
    world = scripted(
        open_map(3, 5),
        [[1, 1]],
        [[2, 4]],
        [[1, 0]],
        [[1, 4]],
        blind_obstacle_fraction=1.0,
        obstacle_patience=patience,
        **LONG,
    )
    assert world.obstacles.blind.tolist() == [True]
    for _ in range(patience):
        stay(world, 1)
        assert obstacle_pos(world) == (1, 0)
    stay(world, 1)
    assert obstacle_pos(world) in {(0, 1), (2, 1)}


def test_seeing_obstacle_goes_around_an_agent_at_once():
    world = scripted(
        open_map(3, 5), [[1, 1]], [[2, 4]], [[1, 0]], [[1, 4]], blind_obstacle_fraction=0.0, **LONG
    )
    assert world.obstacles.blind.tolist() == [False]
    stay(world, 1)
    assert obstacle_pos(world) in {(0, 1), (2, 1)}


def test_blind_obstacle_with_zero_patience_goes_around_at_once():
    world = scripted(
        open_map(3, 5),
        [[1, 1]],
        [[2, 4]],
        [[1, 0]],
        [[1, 4]],
        blind_obstacle_fraction=1.0,
        obstacle_patience=0,
        **LONG,
    )
    stay(world, 1)
    assert obstacle_pos(world) in {(0, 1), (2, 1)}


def test_blind_obstacle_waits_again_behind_the_next_agent():
    # Corridor: the obstacle can only wait, never pass; it stays put and never enters the agent.
    world = scripted(
        "#####\n.....\n#####",
        [[1, 2]],
        [[1, 4]],
        [[1, 0]],
        [[1, 3]],
        blind_obstacle_fraction=1.0,
        obstacle_patience=1,
        **LONG,
    )
    for _ in range(6):
        stay(world, 1)
        assert obstacle_pos(world) in {(1, 0), (1, 1)}


def test_sixty_percent_of_obstacles_are_blind_by_default():
    assert make_env_config({}).blind_obstacle_fraction == 0.6
    world = GridWorld(
        {"map_ascii": open_map(10, 10), "num_agents": 4, "num_dynamic_obstacles": 30, "seed": 5}
    )
    shares = []
    for s in range(60):
        world.reset(seed=s)
        shares.append(world.obstacles.blind.mean())
    assert np.mean(shares) == pytest.approx(0.6, abs=0.04)
    assert np.std(shares) > 0.0  # drawn per obstacle, not a fixed split


@pytest.mark.parametrize("fraction", [0.0, 1.0])
def test_blind_fraction_extremes(fraction):
    world = make_world(open_map(6, 6), 2, 12, blind_obstacle_fraction=fraction)
    for s in range(5):
        world.reset(seed=s)
        assert (world.obstacles.blind == bool(fraction)).all()


def test_obstacle_goals_and_starts_avoid_agents_goals_and_starts():
    # A small map with many obstacles: goals are redrawn often.
    world = make_world(open_map(6, 6), 6, 10, seed=7, **LONG)
    rng = np.random.default_rng(3)
    for s in range(10):
        world.reset(seed=s)
        assert not set(world.obstacles.pos.tolist()) & agent_cells(world)
        agent_goals = set(world.goals.tolist())
        for _ in range(40):
            assert not set(world.obstacles.goal.tolist()) & agent_goals
            world.step(rng.integers(0, world.num_actions, world.num_agents))
            if world.episode_over:
                break


def test_obstacle_goal_never_an_agents_goal_in_a_small_pocket():
    # A two-cell pocket (0,0)-(0,1) beside a large room; agent 0 starts at (0,0), goal (0,1).
    pocket = "..#" + "." * 17 + "\n" + "###" + "." * 17 + "\n" + open_map(8, 20)
    world = make_world(pocket, 1, 1)
    for s in range(5):
        world.reset(
            seed=s, options={"starts": [[0, 0]], "goals": [[0, 1]], "obstacle_positions": [[0, 1]]}
        )
        assert world.obstacles.goal[0] != world.goals[0], s
