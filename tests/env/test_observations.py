"""Hand-checked observation windows (observations module docstring)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from grid_helpers import (
    DOWN,
    LEFT,
    RIGHT,
    STAY,
    UP,
    act,
    make_world,
    open_map,
    scripted,
)

from rllib_abmapper.env.grid_world import GridWorld

STATIC, AGENTS, OBSTACLES, PATH, SUBGOAL = range(5)


def cell(world: GridWorld, grid: np.ndarray, agent: int, channel: int, rc) -> float:
    """The value agent `agent` sees at absolute cell `rc` in `channel`."""
    r = world.config.obs_radius
    ar, ac = world.positions[agent]
    return float(grid[agent, channel, rc[0] - ar + r, rc[1] - ac + r])


def marked(world: GridWorld, grid: np.ndarray, agent: int, channel: int) -> dict:
    """{absolute (row, col): value} of the non-zero window cells of one channel."""
    r = world.config.obs_radius
    ar, ac = (int(v) for v in world.positions[agent])
    win = grid[agent, channel]
    return {(int(i) - r + ar, int(j) - r + ac): float(win[i, j]) for i, j in np.argwhere(win != 0)}


# ------------------------------------------------------------------------------------------------
# Channel 0: static obstacles, off-map


def test_off_map_cells_read_one_in_channel_0():
    world = scripted(open_map(3, 3), [[0, 0]], [[2, 2]], obs_radius=3)
    grid, _ = world.reset(options={"starts": [[0, 0]], "goals": [[2, 2]]})
    expected = np.ones((7, 7), dtype=np.float32)
    expected[3:6, 3:6] = 0.0  # rows/cols 0..2 of the map
    np.testing.assert_array_equal(grid[0, STATIC], expected)
    for ch in range(1, 5):
        assert (grid[0, ch][expected == 1] == 0).all()  # off-map reads only in channel 0


def test_static_obstacles_in_channel_0():
    ascii_map = "#....\n.#...\n..A#a\n....#\n#...."
    world = make_world(ascii_map, 1, obs_radius=3)
    grid, _ = world.reset()
    walls = np.ones((7, 7), dtype=np.float32)  # a ring of off-map cells around the 5x5 map
    walls[1:6, 1:6] = [[ch == "#" for ch in row] for row in ascii_map.split("\n")]
    np.testing.assert_array_equal(grid[0, STATIC], walls)
    for ch in range(1, 5):
        assert (grid[0, ch][walls == 1] == 0).all()


def test_window_is_centred_on_the_agent():
    ascii_map = "#....\n.....\n.....\n.....\n....."
    world = scripted(ascii_map, [[4, 4]], [[0, 4]], obs_radius=4)
    grid, _ = world.reset(options={"starts": [[4, 4]], "goals": [[0, 4]]})
    assert grid[0, STATIC, 0, 0] == 1.0  # (0, 0) is 4 up, 4 left of the centre
    assert grid[0, STATIC, :5, :5].sum() == 1.0
    assert (grid[0, STATIC, 5:, :] == 1).all() and (grid[0, STATIC, :, 5:] == 1).all()


# ------------------------------------------------------------------------------------------------
# Channel 1: other agents and their fading trails


def test_other_agents_trail_fades_over_three_steps():
    world = scripted(open_map(5, 7), [[2, 3], [0, 1]], [[4, 3], [0, 6]], obs_radius=3)
    values = []
    for _ in range(3):
        out = act(world, STAY, RIGHT)
        values.append(marked(world, out.grid, 0, AGENTS))
    assert values[0] == {(0, 2): 1.0, (0, 1): 0.75}
    assert values[1] == {(0, 3): 1.0, (0, 2): 0.75, (0, 1): 0.5}
    assert values[2] == {(0, 4): 1.0, (0, 3): 0.75, (0, 2): 0.5, (0, 1): 0.25}
    out = act(world, STAY, RIGHT)
    assert marked(world, out.grid, 0, AGENTS) == {
        (0, 5): 1.0,
        (0, 4): 0.75,
        (0, 3): 0.5,
        (0, 2): 0.25,
    }


def test_a_staying_agent_shows_full_value_only():
    world = scripted(open_map(3, 3), [[0, 0], [2, 2]], [[0, 2], [2, 0]], obs_radius=3)
    out = act(world, STAY, STAY)
    assert marked(world, out.grid, 0, AGENTS) == {(2, 2): 1.0}
    assert marked(world, out.grid, 1, AGENTS) == {(0, 0): 1.0}


def test_own_cell_and_own_trail_are_not_shown():
    world = scripted(open_map(5, 7), [[2, 0], [4, 6]], [[2, 6], [0, 6]], obs_radius=7)
    for _ in range(3):
        out = act(world, RIGHT, STAY)
    assert marked(world, out.grid, 0, AGENTS) == {(4, 6): 1.0}
    # The other agent sees the mover's trail.
    assert marked(world, out.grid, 1, AGENTS) == {
        (2, 3): 1.0,
        (2, 2): 0.75,
        (2, 1): 0.5,
        (2, 0): 0.25,
    }


def test_another_agents_trail_crossing_the_own_cell_is_shown():
    world = scripted(open_map(3, 5), [[0, 0], [1, 0]], [[2, 4], [1, 4]], obs_radius=3)
    act(world, STAY, RIGHT)  # B leaves (1, 0)
    out = act(world, DOWN, RIGHT)  # A enters (1, 0), where B stood two steps ago
    assert tuple(world.positions[0]) == (1, 0)
    assert cell(world, out.grid, 0, AGENTS, (1, 0)) == 0.5
    assert marked(world, out.grid, 0, AGENTS) == {(1, 2): 1.0, (1, 1): 0.75, (1, 0): 0.5}
    # B sees A now on (1, 0) and A's trail on (0, 0).
    assert marked(world, out.grid, 1, AGENTS) == {(1, 0): 1.0, (0, 0): 0.75}


def test_another_agent_on_the_own_previous_cell_is_shown():
    world = scripted(open_map(3, 5), [[0, 0], [1, 0]], [[0, 4], [2, 4]], obs_radius=3)
    act(world, RIGHT, STAY)  # A: (0, 0) -> (0, 1)
    out = act(world, STAY, UP)  # B enters A's old cell
    assert tuple(world.positions[1]) == (0, 0)
    assert marked(world, out.grid, 0, AGENTS) == {(0, 0): 1.0, (1, 0): 0.75}


def test_trail_length_one_and_zero():
    world = scripted(
        open_map(3, 5), [[2, 2], [0, 0]], [[2, 4], [0, 4]], obs_radius=3, trail_length=1
    )
    act(world, STAY, RIGHT)
    out = act(world, STAY, RIGHT)
    assert marked(world, out.grid, 0, AGENTS) == {(0, 2): 1.0, (0, 1): 0.5}
    world = scripted(
        open_map(3, 5), [[2, 2], [0, 0]], [[2, 4], [0, 4]], obs_radius=3, trail_length=0
    )
    act(world, STAY, RIGHT)
    out = act(world, STAY, RIGHT)
    assert marked(world, out.grid, 0, AGENTS) == {(0, 2): 1.0}


@pytest.mark.parametrize("mode", ["block", "vanish"])
def test_finished_agents(mode):
    world = scripted(
        open_map(3, 5), [[0, 0], [2, 2]], [[0, 1], [2, 4]], obs_radius=3, finished_agents=mode
    )
    act(world, RIGHT, STAY)
    assert world.active.tolist() == [False, True]
    out = act(world, STAY, STAY)
    assert marked(world, out.grid, 1, AGENTS) == {}  # neither the agent nor its trail
    seen_static = cell(world, out.grid, 1, STATIC, (0, 1))
    assert seen_static == (1.0 if mode == "block" else 0.0)


# ------------------------------------------------------------------------------------------------
# Channel 2: dynamic obstacles


def test_dynamic_obstacles_and_their_trails_in_channel_2():
    world = scripted(
        open_map(3, 7), [[2, 3]], [[2, 0]], [[0, 0]], [[0, 6]], obs_radius=3, budget_factor=10.0
    )
    grid, _ = world.reset(
        options={
            "starts": [[2, 3]],
            "goals": [[2, 0]],
            "obstacle_positions": [[0, 0]],
            "obstacle_goals": [[0, 6]],
        }
    )
    assert marked(world, grid, 0, OBSTACLES) == {(0, 0): 1.0}
    for _ in range(3):
        out = act(world, STAY)
    assert marked(world, out.grid, 0, OBSTACLES) == {
        (0, 3): 1.0,
        (0, 2): 0.75,
        (0, 1): 0.5,
        (0, 0): 0.25,
    }
    assert marked(world, out.grid, 0, AGENTS) == {}  # obstacles only in their own channel


def test_obstacle_trail_on_the_own_cell_is_shown():
    world = scripted(open_map(3, 5), [[0, 0]], [[2, 4]], [[1, 0]], [[1, 4]], obs_radius=3)
    act(world, STAY)  # obstacle (1, 0) -> (1, 1)
    out = act(world, DOWN)  # obstacle -> (1, 2); agent enters (1, 0)
    assert tuple(world.positions[0]) == (1, 0)
    assert marked(world, out.grid, 0, OBSTACLES) == {(1, 2): 1.0, (1, 1): 0.75, (1, 0): 0.5}


# ------------------------------------------------------------------------------------------------
# Channels 3 and 4: guidance path and sub-goal


def path_chain(world: GridWorld, grid: np.ndarray, agent: int):
    """The guidance cells other than the own cell, ordered by distance to the goal."""
    me = tuple(int(v) for v in world.positions[agent])
    dist = world.oracle.distance(int(world.goals[agent]))
    w = world.grid_map.width
    cells = [rc for rc, v in marked(world, grid, agent, PATH).items() if rc != me]
    for v in marked(world, grid, agent, PATH).values():
        assert v == 1.0
    cells.sort(key=lambda rc: -dist[rc[0] * w + rc[1]])
    return me, [int(dist[r * w + c]) for r, c in cells], cells, dist


@pytest.mark.parametrize("guidance_length", [3, 5, 7])
def test_guidance_path_is_a_shortest_path_to_the_goal(guidance_length):
    ascii_map = ".........\n.#######.\n.#.....#.\n.#.....#.\n.####.##.\n........."
    # From (5, 0) to (3, 3) the only short way bends up through the gap at (4, 5): 7 moves.
    world = scripted(ascii_map, [[5, 0]], [[3, 3]], guidance_length=guidance_length)
    grid, _ = world.reset(options={"starts": [[5, 0]], "goals": [[3, 3]]})
    assert world.initial_distance.tolist() == [7]
    me, dists, cells, _ = path_chain(world, grid, 0)
    d0 = int(world.initial_distance[0])
    expected = list(range(d0 - 1, max(d0 - guidance_length, 0) - 1, -1))
    assert dists == expected
    prev = me
    for nxt in cells:  # one move apart, through free cells
        assert max(abs(nxt[0] - prev[0]), abs(nxt[1] - prev[1])) == 1
        assert not world.grid_map.obstacles[nxt]
        prev = nxt


def test_guidance_path_ends_at_the_goal_and_sub_goal_is_the_goal_when_closer():
    world = scripted(open_map(4, 4), [[0, 0]], [[2, 2]])
    grid, vector = world.reset(options={"starts": [[0, 0]], "goals": [[2, 2]]})
    assert marked(world, grid, 0, PATH).keys() - {(0, 0)} == {(1, 1), (2, 2)}
    assert marked(world, grid, 0, SUBGOAL) == {(2, 2): 1.0}
    np.testing.assert_allclose(vector[0], [2 / 3, 2 / 3, 0.25, 1.0, 1.0], rtol=1e-6)


def test_sub_goal_is_three_cells_ahead_and_the_vector():
    world = scripted(open_map(5, 7), [[2, 0]], [[2, 6]])
    grid, vector = world.reset(options={"starts": [[2, 0]], "goals": [[2, 6]]})
    assert marked(world, grid, 0, SUBGOAL) == {(2, 3): 1.0}
    assert marked(world, grid, 0, PATH).keys() - {(2, 0)} == {(2, c) for c in range(1, 7)}
    # (drow/3, dcol/3, atan2(drow, dcol)/pi, remaining/initial, budget share left)
    np.testing.assert_allclose(vector[0], [0.0, 1.0, 0.0, 1.0, 1.0], atol=1e-7)
    assert world.budget.tolist() == [24]
    out = act(world, RIGHT)
    assert marked(world, out.grid, 0, SUBGOAL) == {(2, 4): 1.0}
    np.testing.assert_allclose(out.vector[0], [0.0, 1.0, 0.0, 5 / 6, 23 / 24], rtol=1e-6)


def test_vector_angle_points_at_the_sub_goal():
    world = scripted(open_map(7, 7), [[6, 6]], [[0, 0]])
    grid, vector = world.reset(options={"starts": [[6, 6]], "goals": [[0, 0]]})
    assert marked(world, grid, 0, SUBGOAL) == {(3, 3): 1.0}
    np.testing.assert_allclose(vector[0, :3], [-1.0, -1.0, -0.75], rtol=1e-6)
    world = scripted(open_map(7, 7), [[0, 6]], [[3, 6]])
    _, vector = world.reset(options={"starts": [[0, 6]], "goals": [[3, 6]]})
    np.testing.assert_allclose(vector[0, :3], [1.0, 0.0, 0.5], atol=1e-7)


def test_progress_entry_is_clipped_at_two():
    world = scripted("....", [[0, 2]], [[0, 3]], rewards={"off_route_lambda": 0.0})
    act(world, LEFT)
    out = act(world, LEFT)  # 3 moves from the goal, initially 1
    assert out.vector[0, 3] == pytest.approx(2.0)
    assert out.vector[0, 4] == pytest.approx(2 / 4)


# ------------------------------------------------------------------------------------------------
# Reference encoding


def test_reference_encoding_layout_and_vector():
    world = scripted(
        "....#..\n.......\n.......",
        [[1, 0], [0, 2]],
        [[1, 6], [2, 2]],
        [[2, 5]],
        [[2, 6]],
        observation="reference",
        obs_radius=3,
    )
    grid, vector = world.reset(
        options={
            "starts": [[1, 0], [0, 2]],
            "goals": [[1, 6], [2, 2]],
            "obstacle_positions": [[2, 5]],
            "obstacle_goals": [[2, 6]],
        }
    )
    assert grid.shape == (2, 3, 7, 7) and vector.shape == (2, 3)
    assert grid.dtype == np.float32 and vector.dtype == np.float32
    # Channel 0: off-map, static and the other agent (1.0); never the own cell.
    ch0 = marked(world, grid, 0, 0)
    assert ch0[(0, 2)] == 1.0 and ch0[(-1, 0)] == 1.0 and ch0[(1, -1)] == 1.0
    assert (1, 0) not in ch0
    # Channel 1: dynamic obstacles (and other active agents with trails).
    ch1 = marked(world, grid, 0, 1)
    assert ch1 == {(0, 2): 1.0}  # the obstacle at (2, 5) is outside a radius-3 window
    # Channel 2: path 0.5, sub-goal 1.0.
    ch2 = marked(world, grid, 0, 2)
    assert ch2[(1, 3)] == 1.0
    assert {rc for rc, v in ch2.items() if v == 0.5} - {(1, 0)} == {(1, 1), (1, 2)}
    # Vector: (dx/20, dy/20, atan2(dy, dx)), x the column, y the row offset.
    np.testing.assert_allclose(vector[0], [3 / 20, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(vector[1], [0.0, 2 / 20, math.atan2(2, 0)], rtol=1e-6)


def test_reference_encoding_trails_and_own_cell():
    world = scripted(
        open_map(3, 5),
        [[0, 0], [1, 0]],
        [[2, 4], [1, 4]],
        [[2, 0]],
        [[2, 4]],
        observation="reference",
        obs_radius=3,
    )
    act(world, STAY, RIGHT)  # B leaves (1, 0); the obstacle (2, 0) -> (2, 1)
    out = act(world, DOWN, RIGHT)  # A enters (1, 0)
    assert tuple(world.positions[0]) == (1, 0)
    ch1 = marked(world, out.grid, 0, 1)
    assert ch1[(1, 0)] == 0.5  # B's trail on the own cell
    assert ch1[(1, 2)] == 1.0 and ch1[(1, 1)] == 0.75
    assert ch1[(2, 2)] == 1.0 and ch1[(2, 1)] == 0.75 and ch1[(2, 0)] == 0.5  # obstacle
    assert (0, 0) not in ch1  # own trail hidden
    ch0 = marked(world, out.grid, 0, 0)
    assert ch0.get((1, 2)) == 1.0  # the other agent, current cell only
    assert (1, 1) not in ch0 and (1, 0) not in ch0


def test_reference_obstacle_trail_on_own_cell_is_kept():
    world = scripted(
        open_map(3, 5),
        [[0, 0]],
        [[2, 4]],
        [[1, 0]],
        [[1, 4]],
        observation="reference",
        obs_radius=3,
    )
    act(world, STAY)
    out = act(world, DOWN)
    assert tuple(world.positions[0]) == (1, 0)
    assert marked(world, out.grid, 0, 1) == {(1, 2): 1.0, (1, 1): 0.75, (1, 0): 0.5}


# ------------------------------------------------------------------------------------------------
# Sizes and types


@pytest.mark.parametrize("encoding", ["default", "reference"])
@pytest.mark.parametrize("radius", [3, 4, 7, 15])
def test_obs_radius_sets_the_window_size_and_dtype_is_float32(encoding, radius):
    world = GridWorld(
        {"scenario": "tiny", "seed": 0, "obs_radius": radius, "observation": encoding}
    )
    grid, vector = world.reset()
    channels, dims = (5, 5) if encoding == "default" else (3, 3)
    size = 2 * radius + 1
    assert grid.shape == (4, channels, size, size)
    assert vector.shape == (4, dims)
    assert grid.dtype == np.float32 and vector.dtype == np.float32
    out = act(world, *([UP] * 4))
    assert out.grid.shape == grid.shape and out.grid.dtype == np.float32
    assert out.vector.dtype == np.float32 and out.rewards.dtype == np.float32
    assert np.isfinite(out.grid).all() and np.isfinite(out.vector).all()
    assert out.grid.min() >= 0.0 and out.grid.max() <= 1.0


@pytest.mark.parametrize("encoding", ["default", "reference"])
def test_waiting_entry_counts_steps_on_the_cell_and_resets_on_a_move(encoding):
    # Agent 1 stands still; agent 0 walks into a wall (a failed move is a step on the cell too),
    # then moves away.
    world = scripted(
        open_map(3, 6),
        [[0, 0], [2, 0]],
        [[0, 5], [2, 5]],
        observation=encoding,
        observe_waiting=True,
    )
    plain = scripted(open_map(3, 6), [[0, 0], [2, 0]], [[0, 5], [2, 5]], observation=encoding)
    assert world.last_observation[1].shape[1] == plain.last_observation[1].shape[1] + 1
    seen = []
    for actions in [(UP, STAY)] * 12 + [(RIGHT, STAY)]:
        out = act(world, *actions)
        seen.append(out.vector[:, -1].tolist())
    assert seen[0] == pytest.approx([0.1, 0.1])
    assert seen[4] == pytest.approx([0.5, 0.5])
    assert seen[11] == pytest.approx([1.0, 1.0])  # clipped at WAIT_SCALE steps
    assert seen[12] == pytest.approx([0.0, 1.0])
    # The other entries are those of the plain vector.
    for actions in [(UP, STAY)] * 12 + [(RIGHT, STAY)]:
        ref = act(plain, *actions)
    np.testing.assert_array_equal(out.vector[:, :-1], ref.vector)
    np.testing.assert_array_equal(out.grid, ref.grid)
