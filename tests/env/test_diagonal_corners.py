"""`diagonal_corners: forbid` everywhere a move rule is read: neighbour table, components, distance
fields (also around finished agents), the obstacles' and LRA*'s moves. The scripted squeezes are
in test_step_rules.py."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.distance_fields import UNREACHABLE, DistanceOracle
from rllib_abmapper.env.grid_map import GridMap, action_deltas
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def reference_moves(grid: np.ndarray, r: int, c: int, forbid: bool) -> list[tuple[int, int]]:
    """The rule written out cell by cell: the free cells one move from a free (r, c)."""
    h, w = grid.shape
    out = []
    for dr, dc in action_deltas(8)[1:].tolist():
        nr, nc = r + dr, c + dc
        if not (0 <= nr < h and 0 <= nc < w) or grid[nr, nc]:
            continue
        if forbid and dr and dc and (grid[r, nc] or grid[nr, c]):
            continue
        out.append((nr, nc))
    return out


def reference_distances(
    grid: np.ndarray, goal: tuple[int, int], forbid: bool, blocked: np.ndarray | None = None
) -> np.ndarray:
    """Breadth-first move counts to `goal` (moves are symmetric), UNREACHABLE where none.

    `blocked` cells (finished agents) cannot be entered but, not being static, do not stop a
    diagonal from passing them.
    """
    blocked = np.zeros_like(grid) if blocked is None else blocked
    dist = np.full(grid.shape, int(UNREACHABLE), dtype=np.int64)
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for cell in reference_moves(grid, r, c, forbid):
            if dist[cell] == UNREACHABLE and not blocked[cell]:
                dist[cell] = dist[r, c] + 1
                queue.append(cell)
    return dist


grids = st.integers(2, 9).flatmap(
    lambda h: st.integers(2, 9).flatmap(
        lambda w: st.lists(st.booleans(), min_size=h * w, max_size=h * w).map(
            lambda cells: np.array(cells, dtype=bool).reshape(h, w)
        )
    )
)


@settings(max_examples=80, deadline=None)
@given(grid=grids, corners=st.sampled_from(["cut", "forbid"]))
def test_neighbour_table_and_distances_follow_the_rule(grid, corners):
    if grid.all():
        grid = grid.copy()
        grid[0, 0] = False
    gm = GridMap(grid)
    forbid = corners == "forbid"
    table = gm.neighbours(8, corners)
    w = gm.width
    for cell in gm.free_cells.tolist():
        r, c = divmod(cell, w)
        got = sorted(divmod(int(t), w) for t in table[cell, 1:] if t >= 0)
        assert got == sorted(reference_moves(grid, r, c, forbid))
    oracle = DistanceOracle(gm, 8, diagonal_corners=corners)
    goal = int(gm.free_cells[-1])
    expected = reference_distances(grid, divmod(goal, w), forbid).ravel()
    free = ~grid.ravel()
    np.testing.assert_array_equal(oracle.distance(goal)[free], expected[free])
    # The next-cell table walks a shortest path under the same rule.
    nxt = oracle.next[oracle.slots(np.array([goal]))[0]]
    reachable = free & (expected < UNREACHABLE) & (np.arange(gm.num_cells) != goal)
    steps = nxt[reachable]
    assert (expected[steps] == expected[reachable] - 1).all()
    if forbid:
        assert not gm.corner_cells(np.flatnonzero(reachable), steps).any()
    # Components: two free cells share a label exactly when one reaches the other by the rule.
    labels = gm.components(8, corners)
    for cell in gm.free_cells.tolist():
        reach = reference_distances(grid, divmod(cell, w), forbid).ravel() < UNREACHABLE
        np.testing.assert_array_equal((labels == labels[cell])[free], reach[free])


@settings(max_examples=30, deadline=None)
@given(grid=grids, data=st.data())
def test_distances_around_blocked_cells_follow_the_rule(grid, data):
    if (~grid).sum() < 2:
        grid = np.zeros_like(grid)
    gm = GridMap(grid)
    free = gm.free_cells
    goal = int(free[0])
    blocked_cells = data.draw(st.lists(st.sampled_from(free[1:].tolist()), max_size=3))
    blocked = np.zeros(gm.num_cells, dtype=bool)
    blocked[blocked_cells] = True
    oracle = DistanceOracle(gm, 8, diagonal_corners="forbid")
    dist, _ = oracle.tables_without(np.array([goal]), blocked)
    expected = reference_distances(
        grid, divmod(goal, gm.width), True, blocked.reshape(grid.shape)
    ).ravel()
    keep = ~(grid.ravel() | blocked)
    np.testing.assert_array_equal(dist[0][keep], expected[keep])


def test_forbid_distances_are_never_shorter_and_longer_on_warehouses():
    world_cut = GridWorld({"scenario": "crowded_1", "map_seed": 3})
    world_forbid = GridWorld({"scenario": "crowded_1", "map_seed": 3, "diagonal_corners": "forbid"})
    goals = world_cut.grid_map.free_cells[::7]
    cut = np.stack([world_cut.oracle.distance(g) for g in goals])
    forbid = np.stack([world_forbid.oracle.distance(g) for g in goals])
    free = ~world_cut.grid_map.obstacles.ravel()
    assert (forbid[:, free] >= cut[:, free]).all()
    assert (forbid[:, free] > cut[:, free]).any()
    assert (forbid[:, free] < UNREACHABLE).all()  # a generated map stays one component


def corner_cells_in_episodes(corners: str, episodes: int) -> tuple[int, int, list[float]]:
    """(agent, obstacle) moves past static corners and success rates of LRA* on crowded I."""
    world = GridWorld({"scenario": "crowded_1", "map_seed": 5, "diagonal_corners": corners})
    policy = LRAStarPolicy(seed=0)
    agent_cuts = obstacle_cuts = 0
    success = []
    for episode in range(episodes):
        world.reset(seed=episode)
        while not world.episode_over:
            agents, obstacles = world.cells.copy(), world.obstacle_cells.copy()
            world.step(policy.act(world))
            agent_cuts += int(world.grid_map.corner_cells(agents, world.cells).astype(bool).sum())
            obstacle_cuts += int(
                world.grid_map.corner_cells(obstacles, world.obstacle_cells).astype(bool).sum()
            )
        success.append(world.metrics()["success_rate"])
    return agent_cuts, obstacle_cuts, success


@pytest.mark.parametrize("corners", ["cut", "forbid"])
def test_lra_star_and_obstacles_cut_corners_only_under_cut(corners):
    agent_cuts, obstacle_cuts, success = corner_cells_in_episodes(corners, 3)
    if corners == "cut":
        assert agent_cuts > 0 and obstacle_cuts > 0  # the counter sees them
    else:
        assert agent_cuts == 0 and obstacle_cuts == 0
    assert np.mean(success) > 0.8  # and LRA* still gets the team home
