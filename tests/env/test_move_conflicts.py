import numpy as np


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
