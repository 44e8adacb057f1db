import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st


def test_settle_by_priority_lets_one_contender_per_cell_and_per_crossing_go():
    from rllib_abmapper.env.grid_map import GridMap
    from rllib_abmapper.env.move_conflicts import settle_by_priority

    gm = GridMap(np.zeros((4, 4), dtype=bool))
    cell = lambda r, c: r * 4 + c
    # 0 and 1 both enter (1, 1); 2 and 3 cross diagonally in the block at (2, 2); 4 moves alone;
    # 5 stays on its cell.
    src = np.array([cell(0, 0), cell(0, 2), cell(2, 2), cell(2, 3), cell(0, 3), cell(3, 0)])
    dst = np.array([cell(1, 1), cell(1, 1), cell(3, 3), cell(3, 2), cell(1, 3), cell(3, 0)])
    moving = np.array([True, True, True, True, True, False])
    go = settle_by_priority(src, dst, moving, np.array([0.2, 0.9, 0.7, 0.1, 0.5, 1.0]), gm)
    assert go.tolist() == [False, True, True, False, True, False]
    go = settle_by_priority(src, dst, moving, np.array([0.9, 0.2, 0.1, 0.7, 0.5, 1.0]), gm)
    assert go.tolist() == [True, False, False, True, True, False]


@settings(max_examples=60, deadline=None)
@given(
    height=st.integers(1, 7),
    width=st.integers(1, 7),
    density=st.floats(0.0, 0.5),
    connectivity=st.sampled_from([4, 8]),
    corners=st.sampled_from(["cut", "forbid"]),
    seed=st.integers(0, 2**16),
)
def test_key_lookups_equal_crossing_keys_on_any_map(
    height, width, density, connectivity, corners, seed
):
    """The step's lookups (`move_keys`, `step_key_tables`) give `crossing_keys` for every move."""
    from rllib_abmapper.env.grid_map import GridMap
    from rllib_abmapper.env.move_conflicts import crossing_keys, move_keys, step_key_tables

    gm = GridMap(np.random.default_rng(seed).random((height, width)) < density)
    neighbours = gm.neighbours(connectivity, corners)
    src = np.broadcast_to(np.arange(gm.num_cells)[:, None], neighbours.shape)
    src, dst = src[neighbours >= 0], neighbours[neighbours >= 0]
    expected = crossing_keys(src, dst, gm)
    assert np.array_equal(move_keys(neighbours, gm)[neighbours >= 0], expected)
    tables = step_key_tables(width)
    assert (tables is None) == (width < 3)
    if tables is not None:
        scale, offset = tables
        assert np.array_equal(scale[dst - src] * np.minimum(src, dst) + offset[dst - src], expected)
