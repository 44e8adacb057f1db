from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.map_generator import (
    MAP_GENERATORS,
    empty_map,
    generate_map,
    random_map,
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
    assert MAP_GENERATORS == ("warehouse", "random", "empty")
    for name in MAP_GENERATORS:
        gm = generate_map(name, 12, 14, 0.2, 5)
        assert gm.obstacles.shape == (12, 14)
        assert gm.name.startswith(name)
    np.testing.assert_array_equal(
        generate_map("warehouse", 25, 31, 0.27, 2).obstacles,
        warehouse_map(25, 31, 0.27, 2).obstacles,
    )


def test_generate_map_errors():
    with pytest.raises(ValueError, match=r"map_generator.*warehouse, random, empty"):
        generate_map("maze", 10, 10, 0.2, 0)
    for density in (-0.1, 0.6, 0.9):
        with pytest.raises(ValueError, match="obstacle_density"):
            generate_map("warehouse", 10, 10, density, 0)
    with pytest.raises(ValueError, match="height"):
        generate_map("random", 1, 10, 0.2, 0)
    with pytest.raises(ValueError, match="width"):
        warehouse_map(10, 1, 0.2, 0)
    with pytest.raises(ValueError, match="height"):
        empty_map(0, 5)
