from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.distance_fields import UNREACHABLE
from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.map_generator import (
    MAP_GENERATORS,
    empty_map,
    generate_map,
    maze_map,
    random_map,
    rooms_map,
    warehouse_map,
)

CROSS = ndimage.generate_binary_structure(2, 1)


def _assert_valid(gm: GridMap, density: float) -> None:
    assert abs(gm.obstacle_density - density) <= 0.01
    _, components = ndimage.label(~gm.obstacles, structure=CROSS)
    assert components == 1


@pytest.mark.parametrize("generator", [warehouse_map, random_map])
@pytest.mark.parametrize(
    ("height", "width", "density"),
    [(25, 31, 0.27), (60, 65, 0.26), (15, 15, 0.05), (15, 15, 0.35), (120, 130, 0.35)],
)
def test_density_and_single_component(generator, height, width, density):
    for seed in range(4):
        gm = generator(height, width, density, seed)
        assert gm.obstacles.shape == (height, width)
        _assert_valid(gm, density)


@pytest.mark.parametrize("generator", [warehouse_map, random_map])
def test_density_sweep(generator):
    for i, density in enumerate(np.linspace(0.05, 0.35, 7)):
        for height, width in ((15, 15), (33, 20), (47, 52)):
            _assert_valid(generator(height, width, float(density), seed=i), float(density))


@pytest.mark.parametrize("generator", [warehouse_map, random_map])
def test_high_density_and_tiny_maps_stay_connected(generator):
    for seed in range(3):
        _assert_valid(generator(20, 20, 0.55, seed), 0.55)
        gm = generator(2, 3, 0.3, seed)
        _, components = ndimage.label(~gm.obstacles, structure=CROSS)
        assert components == 1


@pytest.mark.parametrize("generator", [warehouse_map, random_map])
def test_deterministic_and_seed_dependent(generator):
    a = generator(25, 31, 0.27, 7)
    b = generator(25, 31, 0.27, 7)
    np.testing.assert_array_equal(a.obstacles, b.obstacles)
    others = [generator(25, 31, 0.27, s).obstacles for s in range(8, 12)]
    assert all(not np.array_equal(a.obstacles, o) for o in others)


def test_warehouse_has_shelf_blocks():
    gm = warehouse_map(60, 65, 0.26, 0)
    labels, count = ndimage.label(gm.obstacles, structure=CROSS)
    sizes = np.bincount(labels.ravel())[1:]
    # mostly multi-cell shelf blocks, not scattered single cells
    assert sizes[sizes >= 4].sum() > 0.8 * gm.obstacles.sum()
    assert count > 20


def test_names_and_empty():
    assert warehouse_map(25, 31, 0.27, 3).name == "warehouse-25x31-d0.27-s3"
    assert random_map(25, 31, 0.27, 3).name == "random-25x31-d0.27-s3"
    gm = empty_map(4, 6)
    assert gm.obstacles.shape == (4, 6) and not gm.obstacles.any()
    assert warehouse_map(10, 10, 0.0, 1).obstacles.sum() == 0


def test_generate_map_dispatch():
    assert MAP_GENERATORS == ("warehouse", "random", "empty", "maze", "rooms")
    for name in MAP_GENERATORS:
        gm = generate_map(name, 12, 14, 0.2, 5)
        assert gm.obstacles.shape == (12, 14)
        assert gm.name.startswith(name)
    np.testing.assert_array_equal(
        generate_map("warehouse", 25, 31, 0.27, 2).obstacles,
        warehouse_map(25, 31, 0.27, 2).obstacles,
    )


def test_generate_map_errors():
    with pytest.raises(ValueError, match=r"map_generator.*warehouse, random, empty, maze, rooms"):
        generate_map("cave", 10, 10, 0.2, 0)
    for density in (-0.1, 0.6, 0.9):
        with pytest.raises(ValueError, match="obstacle_density"):
            generate_map("warehouse", 10, 10, density, 0)
    with pytest.raises(ValueError, match="height"):
        generate_map("random", 1, 10, 0.2, 0)
    with pytest.raises(ValueError, match="width"):
        warehouse_map(10, 1, 0.2, 0)
    with pytest.raises(ValueError, match="height"):
        empty_map(0, 5)


# ------------------------------------------------------------------------------------------------
# Mazes and rooms


def _one_component(gm: GridMap) -> bool:
    _, components = ndimage.label(~gm.obstacles, structure=CROSS)
    return components == 1


def _free_2x2_blocks(gm: GridMap) -> int:
    free = ~gm.obstacles
    return int((free[:-1, :-1] & free[1:, :-1] & free[:-1, 1:] & free[1:, 1:]).sum())


def _four_edges(gm: GridMap) -> int:
    free = ~gm.obstacles
    return int((free[:, :-1] & free[:, 1:]).sum() + (free[:-1] & free[1:]).sum())


@pytest.mark.parametrize("family", ["maze", "rooms"])
def test_new_families_are_deterministic_per_seed_and_differ_across_seeds(family):
    a = generate_map(family, 33, 33, 0.0, 7)
    np.testing.assert_array_equal(a.obstacles, generate_map(family, 33, 33, 0.0, 7).obstacles)
    others = [generate_map(family, 33, 33, 0.0, s).obstacles for s in range(8, 12)]
    assert all(not np.array_equal(a.obstacles, o) for o in others)


def test_maze_corridors_are_one_wide_and_connected():
    for seed in range(5):
        gm = maze_map(33, 33, 0.2, seed)
        assert _one_component(gm)
        assert _free_2x2_blocks(gm) == 0
        assert 0.3 < gm.obstacle_density < 0.5  # corridors and walls, not open space


def test_maze_loop_fraction_zero_is_a_tree_and_one_opens_every_wall():
    tree = maze_map(33, 33, 0.0, 3)
    free = int((~tree.obstacles).sum())
    assert _one_component(tree) and _four_edges(tree) == free - 1  # connected, no cycle
    lattice = maze_map(33, 33, 1.0, 3)
    # Every cell with an even row or column is free; pillars at odd (row, col).
    rows, cols = np.indices((33, 33))
    np.testing.assert_array_equal(lattice.obstacles, (rows % 2 == 1) & (cols % 2 == 1))
    loops = [_four_edges(maze_map(33, 33, f, 3)) for f in (0.0, 0.2, 0.5, 1.0)]
    assert loops == sorted(loops) and len(set(loops)) == 4


def test_rooms_have_the_given_size_and_doors_in_every_wall():
    for doors in (1, 2, 3):
        gm = rooms_map(32, 32, 7, doors, 0)
        assert _one_component(gm)
        grid = gm.obstacles
        walls = [7, 15, 23]  # the last band, rows 24-31, takes the rest of the side
        bands = [(0, 7), (8, 15), (16, 23), (24, 32)]
        for r0, r1 in bands:
            for c0, c1 in bands:
                assert not grid[r0:r1, c0:c1].any()  # each room is free
        for w in walls:
            for c0, c1 in bands:  # the wall between rooms (above, below) at these columns
                assert int((~grid[w, c0:c1]).sum()) == doors
                assert int((~grid[c0:c1, w]).sum()) == doors
        assert grid[np.ix_(walls, walls)].all()  # crossings stay walls


def test_rooms_wall_shorter_than_its_doors_opens_fully():
    gm = rooms_map(12, 12, 2, 5, 1)  # walls of 2 cells between rooms of 2 x 2
    assert _one_component(gm)
    assert int((~gm.obstacles[2, 0:2]).sum()) == 2


def test_rooms_and_maze_errors_name_the_parameter():
    with pytest.raises(ValueError, match=r"room_size must be an integer from 2 to 30 on a 32 x 32"):
        rooms_map(32, 32, 31, 1, 0)
    with pytest.raises(ValueError, match=r"doors_per_wall must be an integer from 1 to"):
        rooms_map(32, 32, 7, 0, 0)
    with pytest.raises(ValueError, match=r"map_generator rooms needs a side of at least 4"):
        rooms_map(3, 3, 2, 1, 0)
    with pytest.raises(ValueError, match=r"maze_loop_fraction .*\[0, 1\]"):
        maze_map(33, 33, 1.5, 0)


@settings(max_examples=60, deadline=None)
@given(
    height=st.integers(2, 70),
    width=st.integers(2, 70),
    loop_fraction=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_maze_any_size_is_connected_one_wide_and_seeded(height, width, loop_fraction, seed):
    gm = generate_map("maze", height, width, 0.0, seed, loop_fraction=loop_fraction)
    assert gm.obstacles.shape == (height, width)
    assert _one_component(gm) and _free_2x2_blocks(gm) == 0
    again = generate_map("maze", height, width, 0.0, seed, loop_fraction=loop_fraction)
    np.testing.assert_array_equal(gm.obstacles, again.obstacles)


@settings(max_examples=60, deadline=None)
@given(
    height=st.integers(4, 70),
    width=st.integers(4, 70),
    data=st.data(),
    seed=st.integers(0, 2**31 - 1),
)
def test_rooms_any_size_is_connected_and_seeded(height, width, data, seed):
    room_size = data.draw(st.integers(2, max(height, width) - 2), label="room_size")
    doors = data.draw(st.integers(1, 4), label="doors_per_wall")
    gm = rooms_map(height, width, room_size, doors, seed)
    assert gm.obstacles.shape == (height, width)
    assert _one_component(gm)
    # Walls every room_size + 1 cells, never on the last row or column; each wall segment
    # between two rooms has its doors, or is all door when shorter than that.
    wall_rows = list(range(room_size, height - 1, room_size + 1))
    wall_cols = list(range(room_size, width - 1, room_size + 1))
    on_wall = np.zeros((height, width), dtype=bool)
    on_wall[wall_rows] = True
    on_wall[:, wall_cols] = True
    assert not (gm.obstacles & ~on_wall).any()
    pairs = ((wall_rows, wall_cols, gm.obstacles), (wall_cols, wall_rows, gm.obstacles.T))
    for lines, crossing, grid in pairs:
        across = np.setdiff1d(np.arange(grid.shape[1]), crossing)
        for seg in np.split(across, np.flatnonzero(np.diff(across) > 1) + 1):
            for line in lines:
                assert int((~grid[line, seg]).sum()) == min(doors, seg.size)
    np.testing.assert_array_equal(
        gm.obstacles, rooms_map(height, width, room_size, doors, seed).obstacles
    )


@settings(max_examples=40, deadline=None)
@given(
    generator=st.sampled_from(["warehouse", "random"]),
    height=st.integers(2, 60),
    width=st.integers(2, 60),
    density=st.floats(0.0, 0.55),
    seed=st.integers(0, 2**31 - 1),
)
def test_density_families_any_size_hit_the_density_in_one_component(
    generator, height, width, density, seed
):
    gm = generate_map(generator, height, width, density, seed)
    assert int(gm.obstacles.sum()) == round(density * height * width)
    assert _one_component(gm)


@settings(max_examples=60, deadline=None)
@given(
    family=st.sampled_from(["maze", "rooms"]),
    height=st.integers(2, 40),
    width=st.integers(2, 40),
    loop_fraction=st.floats(-0.1, 1.1),
    room_size=st.integers(1, 45),
    doors=st.integers(0, 5),
    corners=st.sampled_from(["cut", "forbid"]),
    num_agents=st.integers(1, 12),
)
def test_family_settings_give_a_solvable_world_or_one_line_naming_the_field(
    family, height, width, loop_fraction, room_size, doors, corners, num_agents
):
    config = {
        "scenario": "tiny",
        "map_generator": family,
        "map_height": height,
        "map_width": width,
        "maze_loop_fraction": loop_fraction,
        "room_size": room_size,
        "doors_per_wall": doors,
        "diagonal_corners": corners,
        "num_agents": num_agents,
    }
    try:
        world = GridWorld(config)
    except ConfigError as err:
        message = str(err)
        assert "\n" not in message
        fields = ("maze_loop_fraction", "room_size", "doors_per_wall", "map_generator rooms")
        assert any(
            f in message for f in (*fields, "num_agents", "num_dynamic_obstacles", "goal_range")
        ), message
        return
    world.reset(seed=0)
    assert (world.initial_distance < UNREACHABLE).all()  # every goal reachable under the rule
