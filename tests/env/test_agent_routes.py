"""Routes re-planned around finished agents (`route_planning: around_finished`)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from grid_helpers import RIGHT, STAY, act, pos, rc, scripted

from rllib_abmapper.env.distance_fields import UNREACHABLE
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.lra_star import LRAStarPolicy

# Agent 1 walks along row 0 to (0, 6); agent 0 finishes on (0, 3), in its way. The way around
# is down column 0, along row 2 and up column 6: 8 moves instead of 6.
LOOP = ".......\n.#####.\n......."
TASKS = {"starts": [[0, 2], [0, 0]], "goals": [[0, 3], [0, 6]]}


def loop_world(mode: str) -> GridWorld:
    return scripted(
        LOOP, TASKS["starts"], TASKS["goals"], route_planning=mode, rewards={"off_route_lambda": 0}
    )


def path_cells(world: GridWorld, agent: int) -> list[tuple[int, int]]:
    return [rc(world, c) for c in world._path[agent]]


def bfs(world: GridWorld, goal: int, blocked: np.ndarray) -> np.ndarray:
    """Moves from every cell to `goal` avoiding `blocked`, by a plain breadth-first search."""
    nbrs = world.grid_map.neighbours(world.config.connectivity)
    dist = np.full(world.grid_map.num_cells, UNREACHABLE, dtype=np.int64)
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        cell = queue.popleft()
        for nxt in nbrs[cell, 1:]:
            if nxt >= 0 and not blocked[nxt] and dist[nxt] == UNREACHABLE:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    return dist


def test_a_finished_agent_in_the_way_reroutes_the_guidance_path_and_distance():
    world = loop_world("around_finished")
    assert world.routes.distance(world.hist[0]).tolist() == [1, 6]
    assert (0, 3) in path_cells(world, 1)
    vector = act(world, RIGHT, STAY).vector
    assert world.status.tolist() == [1, 0]  # agent 0 is finished on (0, 3)
    assert world.routes.distance(world.hist[0])[1] == 8
    path = path_cells(world, 1)
    assert (0, 3) not in path
    assert path[:3] == [(0, 0), (1, 0), (2, 1)]
    np.testing.assert_allclose(vector[1, 3], 8 / 6)  # remaining over initial distance


def test_an_agent_that_timed_out_in_the_way_is_routed_around_too():
    # Budget 1 x 2 moves: agent 0 stands on (0, 3) for two steps and times out there.
    world = scripted(
        LOOP,
        [[0, 3], [0, 0]],
        [[0, 5], [0, 6]],
        route_planning="around_finished",
        budget_factor=1.0,
    )
    act(world, STAY, STAY)
    assert world.routes.distance(world.hist[0])[1] == 6
    act(world, STAY, STAY)
    assert world.status.tolist() == [2, 0]  # timed out, active
    assert world.routes.distance(world.hist[0])[1] == 8
    assert (0, 3) not in path_cells(world, 1)


def test_static_routes_keep_the_way_through_the_finished_agent():
    world = loop_world("static")
    act(world, RIGHT, STAY)
    assert world.routes.distance(world.hist[0])[1] == 6
    assert (0, 3) in path_cells(world, 1)


def test_lra_star_goes_around_the_finished_agent():
    world = loop_world("around_finished")
    policy = LRAStarPolicy(seed=0)
    while not world.episode_over:
        world.step(policy.act(world))
    assert world.status.tolist() == [1, 1]
    assert world.arrival[1] == 9  # one step waiting for agent 0, then the 8-move way round


def test_an_agent_walled_in_by_finished_agents_keeps_its_static_route():
    world = scripted(".....", [[0, 1], [0, 0]], [[0, 2], [0, 4]], route_planning="around_finished")
    act(world, RIGHT, STAY)
    assert world.status.tolist() == [1, 0]
    assert world.routes.distance(world.hist[0])[1] == 4
    assert path_cells(world, 1)[1] == (0, 1)
    assert pos(world, 1) == (0, 0)


@pytest.mark.parametrize("seed", [0, 1])
def test_routes_match_a_fresh_search_around_the_finished_agents(seed):
    world = GridWorld(
        {
            "scenario": "tiny",
            "num_agents": 14,
            "map_height": 12,
            "map_width": 12,
            "obstacle_density": 0.2,
            "route_planning": "around_finished",
            "seed": seed,
        }
    )
    policy = LRAStarPolicy(seed=seed)
    checked = replans = 0
    for _ in range(12):
        world.reset()
        while not world.episode_over:
            world.step(policy.act(world))
            here = world.hist[0]
            blocked = np.zeros(world.grid_map.num_cells, dtype=bool)
            blocked[here[~world.active]] = True  # arrived and timed-out agents
            remaining = world.routes.distance(here)
            step_to = world.routes.next_cell(here)
            for i in np.flatnonzero(world.active):
                goal = int(world.goals[i])
                fresh = bfs(world, goal, blocked)
                if blocked[goal] or fresh[here[i]] == UNREACHABLE:  # walled in: static route
                    fresh = world.oracle.distance(int(world.goals[i]))
                else:
                    assert not blocked[step_to[i]]
                assert remaining[i] == fresh[here[i]]
                assert fresh[step_to[i]] == remaining[i] - 1
                checked += 1
        replans += world.routes.replans
    assert checked > 300 and replans >= 5


@pytest.mark.parametrize("mode", ["static", "around_finished"])
def test_a_new_goal_gets_its_own_route_around_what_froze_before(mode):
    # Lifelong tasks give agents new goals mid-episode (AgentRoutes.retarget); in
    # around_finished mode the new route must avoid the cells frozen before it was given.
    world = loop_world(mode)
    act(world, RIGHT, STAY)  # agent 0 finishes on (0, 3)
    goal = 0 * world.grid_map.width + 5  # (0, 5), behind agent 0 for agent 1 on (0, 0)
    world.routes.retarget(np.array([1]), np.array([goal]))
    world.routes.update(world.hist[0], world.status == 0, np.zeros(2, dtype=bool))
    blocked = np.zeros(world.grid_map.num_cells, dtype=bool)
    if mode == "around_finished":
        blocked[world.hist[0][0]] = True
    expected = bfs(world, goal, blocked)
    assert world.routes.goals.tolist() == [3, goal]
    np.testing.assert_array_equal(
        world.routes.distance(world.hist[0])[1], expected[world.hist[0][1]]
    )
    assert world.routes.distance(world.hist[0])[1] == (5 if mode == "static" else 8)
    # Agent 0's route is left alone.
    assert world.routes.distance(world.hist[0])[0] == 0
