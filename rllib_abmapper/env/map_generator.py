"""Seeded map generation: warehouse shelves, random obstacles, empty maps, mazes, rooms with doors.

Every generated map's free cells form a single 4-connected component (hence also a single
8-connected one, under either `diagonal_corners` rule), so any free start can reach any free goal.
`warehouse` and `random` hit their obstacle density to within half a cell (`round(density * H *
W)` obstacle cells exactly); `maze` and `rooms` have the density their structure gives and ignore
`obstacle_density`:

* `maze`: 1-wide corridors. Maze cells sit at even (row, col); the wall cell between two
  neighbouring maze cells is opened on a random spanning tree (a minimum spanning tree of random
  edge weights), then a `loop_fraction` share of the walls it left closed is opened too, which
  makes loops (0: a perfect maze, one path between any two cells; 1: a lattice of corridors
  around single-cell pillars). Cells at odd (row, col) are always walls, so no 2 x 2 block is
  free anywhere; an even side leaves its last row or column wall.
* `rooms`: rooms of `room_size` x `room_size` free cells separated by 1-thick walls (the last
  room of a row or column takes what is left of the side), with `doors_per_wall` 1-wide doors at
  random places in each wall between two neighbouring rooms.

The warehouse and random generators share one repair step: free pockets cut off from the largest free component are
filled, surplus obstacles are removed from the free space's frontier (which can only grow the
component), and missing obstacles are added on cells whose free 4-neighbours stay joined through
their own 3x3 ring (which cannot split the component).
"""

from __future__ import annotations

from numbers import Integral, Real

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from rllib_abmapper.env.grid_map import GridMap

MAP_GENERATORS = ("warehouse", "random", "empty", "maze", "rooms")
#: Smallest room side of the `rooms` generator (a 1-cell room is a corridor junction).
MIN_ROOM_SIZE = 2
#: Most doors per wall (the env field's bound; a wall is never longer than a map side).
MAX_DOORS_PER_WALL = 1024
MAX_OBSTACLE_DENSITY = 0.6

# The 8 neighbours in ring order (each 4-adjacent to the next): N, NE, E, SE, S, SW, W, NW.
_RING = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))
_ORTHOGONAL = (0, 2, 4, 6)
_CROSS = ndimage.generate_binary_structure(2, 1)


def _simple_lut() -> np.ndarray:
    """`(256,)` bool: for a free-neighbour bitmask, whether filling the centre is locally safe.

    Safe means the centre has at least one free 4-neighbour and all of them are joined by a
    path of free ring cells, so any route through the centre can detour around it.
    """
    lut = np.zeros(256, dtype=bool)
    for mask in range(256):
        free = [(mask >> i) & 1 == 1 for i in range(8)]
        label = [-1] * 8
        n = 0
        for start in range(8):
            if free[start] and label[start] < 0:
                stack = [start]
                label[start] = n
                while stack:
                    i = stack.pop()
                    for j in ((i + 1) % 8, (i - 1) % 8):
                        if free[j] and label[j] < 0:
                            label[j] = n
                            stack.append(j)
                n += 1
        orth = {label[i] for i in _ORTHOGONAL if free[i]}
        lut[mask] = len(orth) == 1
    return lut


_SAFE_TO_FILL = _simple_lut()


def _neighbour_mask(free: np.ndarray) -> np.ndarray:
    """`(H, W)` uint8 bitmask of which ring neighbours are free (off-map counts as blocked)."""
    h, w = free.shape
    padded = np.zeros((h + 2, w + 2), dtype=np.uint8)
    padded[1:-1, 1:-1] = free
    mask = np.zeros((h, w), dtype=np.uint8)
    for bit, (dr, dc) in enumerate(_RING):
        mask |= padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] << np.uint8(bit)
    return mask


def _orthogonal_count(cells: np.ndarray) -> np.ndarray:
    """`(H, W)` number of 4-neighbours that are set in `cells` (off-map not counted)."""
    padded = np.pad(cells.astype(np.int8), 1)
    return padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:]


def _is_connected(obstacles: np.ndarray) -> bool:
    _, count = ndimage.label(~obstacles, structure=_CROSS)
    return count <= 1


def _keep_largest_component(obstacles: np.ndarray) -> None:
    """Fills, in place, every free cell outside the largest 4-connected free component."""
    labels, count = ndimage.label(~obstacles, structure=_CROSS)
    if count > 1:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        obstacles |= labels != int(np.argmax(sizes))


def _remove_obstacles(obstacles: np.ndarray, count: int, rng: np.random.Generator) -> None:
    """Frees `count` obstacle cells in place, each 4-adjacent to the (connected) free space.

    Cells with fewer obstacle neighbours go first (lone obstacles, shelf ends), so shelves shrink
    from their tips rather than getting holes.
    """
    while count > 0:
        frontier = obstacles & (_orthogonal_count(~obstacles) > 0)
        if not frontier.any():  # no free cell at all: open one, the rest grows from it
            frontier = obstacles.copy()
            count_now = 1
        else:
            count_now = count
        idx = np.flatnonzero(frontier)
        solid = _orthogonal_count(obstacles).ravel()[idx]
        order = np.lexsort((rng.random(idx.size), solid))
        chosen = idx[order[:count_now]]
        obstacles.ravel()[chosen] = False
        count -= chosen.size


def _add_obstacles(obstacles: np.ndarray, count: int, rng: np.random.Generator, prefer: str) -> int:
    """Blocks up to `count` free cells in place without splitting the free space.

    Args:
        obstacles: the `(H, W)` grid, whose free cells are one 4-connected component.
        count: how many cells to block.
        rng: the generator's random stream.
        prefer: `"attached"` favours cells touching an obstacle (grows shelves), `"lone"` cells
            touching none (scattered clutter), `"any"` has no preference.

    Returns:
        How many cells could not be blocked (0 unless the free space is too small or thin).
    """
    h, w = obstacles.shape
    rows, cols = np.indices((h, w))
    stalls = 0
    while count > 0 and stalls < 8:
        free = ~obstacles
        safe = free & _SAFE_TO_FILL[_neighbour_mask(free)]
        # Cells of one parity class are >= 2 apart (Chebyshev), so their local detours cannot
        # use each other: blocking any subset of them at once keeps the free space connected.
        phase = rng.integers(0, 2, size=2)
        safe &= (rows % 2 == phase[0]) & (cols % 2 == phase[1])
        if prefer != "any":
            touching = _orthogonal_count(obstacles) > 0
            preferred = safe & (touching if prefer == "attached" else ~touching)
            if preferred.any():
                safe = preferred
        idx = np.flatnonzero(safe)
        if idx.size == 0:
            stalls += 1
            continue
        stalls = 0
        # Take a sparse share of the candidates per pass so picks do not form a lattice.
        chosen = rng.choice(idx, size=min(count, max(1, idx.size // 8)), replace=False)
        obstacles.ravel()[chosen] = True
        count -= chosen.size
    if count > 0:  # thin free space (e.g. one-wide loops): check candidates globally
        for cell in rng.permutation(np.flatnonzero(~obstacles)):
            if count == 0:
                break
            obstacles.ravel()[cell] = True
            if _is_connected(obstacles) and (~obstacles).any():
                count -= 1
            else:
                obstacles.ravel()[cell] = False
    return count


def _settle(obstacles: np.ndarray, target: int, rng: np.random.Generator) -> None:
    """Makes the free space one component and the obstacle count exactly `target`, in place."""
    _keep_largest_component(obstacles)
    surplus = int(obstacles.sum()) - target
    if surplus > 0:
        _remove_obstacles(obstacles, surplus, rng)
    elif surplus < 0:
        _add_obstacles(obstacles, -surplus, rng, prefer="attached")


def _check_args(height: int, width: int, obstacle_density: float, seed: int | None = 0) -> None:
    for name, value in (("height", height), ("width", width)):
        if not isinstance(value, Integral) or isinstance(value, bool) or value < 2:
            raise ValueError(f"map {name} must be an integer >= 2, got {value!r}")
    if (
        not isinstance(obstacle_density, Real)
        or isinstance(obstacle_density, bool)
        or not 0.0 <= float(obstacle_density) < MAX_OBSTACLE_DENSITY
    ):
        raise ValueError(
            f"obstacle_density must be a number in [0, {MAX_OBSTACLE_DENSITY}), "
            f"got {obstacle_density!r}"
        )
    if not isinstance(seed, Integral) or isinstance(seed, bool):
        raise TypeError(f"seed must be an integer, got {seed!r}")


def _target_count(height: int, width: int, obstacle_density: float) -> int:
    return round(float(obstacle_density) * height * width)


def _shelf_slots(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """`(K, 4)` int64 `(row0, col0, row1, col1)` candidate shelves, long side along the rows.

    Shelves lie in bands 1-2 rows deep separated by aisles 1-2 rows wide; runs of 2-4 bands share
    one column pattern (shelves 2-6 long, gaps 1-3) so blocks line up in columns, with a wider
    cross aisle between runs. Every two shelves are at least one free cell apart, also
    diagonally.
    """
    slots: list[tuple[int, int, int, int]] = []
    row = int(rng.integers(0, 2))
    while row < height:
        pattern: list[tuple[int, int]] = []
        col = int(rng.integers(0, 3))
        while col < width:
            length = int(rng.integers(2, 7))
            pattern.append((col, min(col + length, width)))
            col += length + int(rng.choice((1, 1, 1, 2, 2, 3)))
        depth = 2 if rng.random() < 0.75 else 1
        for _ in range(int(rng.integers(2, 5))):
            if row >= height:
                break
            bottom = min(row + depth, height)
            slots.extend((row, c0, bottom, c1) for c0, c1 in pattern)
            row = bottom + (1 if rng.random() < 0.8 else 2)
        row += int(rng.integers(0, 2))  # cross aisle between runs of bands
    return np.array(slots, dtype=np.int64).reshape(-1, 4)


def warehouse_map(height: int, width: int, obstacle_density: float, seed: int) -> GridMap:
    """A warehouse-like map: aligned rectangular shelf blocks with aisles, plus a little clutter.

    Shelves are 1-2 cells deep and 2-6 long, laid out in rows (or, for some seeds, columns) with
    aisles between them; a random subset of the candidate shelves is kept so the density is
    approached from below, about 5% of the obstacles are scattered single cells, and the rest is
    made up by growing shelves. The result has exactly `round(obstacle_density * H * W)`
    obstacles and one 4-connected free component.

    Args:
        height: number of rows (>= 2).
        width: number of columns (>= 2).
        obstacle_density: share of obstacle cells, in [0, 0.6).
        seed: the random seed; the same arguments always give the same map.

    Returns:
        The map, named `warehouse-{H}x{W}-d{density:.2f}-s{seed}`.

    Raises:
        ValueError: for sizes < 2 or a density outside [0, 0.6).
        TypeError: for a non-integer seed.
    """
    _check_args(height, width, obstacle_density, seed)
    rng = np.random.default_rng(seed)
    target = _target_count(height, width, obstacle_density)
    vertical = rng.random() < 0.3
    h, w = (width, height) if vertical else (height, width)
    obstacles = np.zeros((h, w), dtype=bool)

    clutter = int(rng.binomial(target, 0.05)) if target else 0
    slots = _shelf_slots(h, w, rng)
    if target and len(slots):
        slots = slots[rng.permutation(len(slots))]
        areas = (slots[:, 2] - slots[:, 0]) * (slots[:, 3] - slots[:, 1])
        budget = target - clutter
        # Greedy fill in random order, skipping shelves that would overshoot the budget.
        total = 0
        keep = np.zeros(len(slots), dtype=bool)
        for i, area in enumerate(areas.tolist()):
            if total + area <= budget:
                keep[i] = True
                total += area
                if total == budget:
                    break
        for r0, c0, r1, c1 in slots[keep].tolist():
            obstacles[r0:r1, c0:c1] = True
    if vertical:
        obstacles = np.ascontiguousarray(obstacles.T)
    _keep_largest_component(obstacles)
    missing = target - int(obstacles.sum())
    if missing > 0 and clutter:
        _add_obstacles(obstacles, min(clutter, missing), rng, prefer="lone")
    _settle(obstacles, target, rng)
    return GridMap(obstacles, name=f"warehouse-{height}x{width}-d{obstacle_density:.2f}-s{seed}")


def random_map(height: int, width: int, obstacle_density: float, seed: int) -> GridMap:
    """Uniform random obstacles, repaired so the free cells form one 4-connected component.

    Args:
        height: number of rows (>= 2).
        width: number of columns (>= 2).
        obstacle_density: share of obstacle cells, in [0, 0.6).
        seed: the random seed; the same arguments always give the same map.

    Returns:
        The map with exactly `round(obstacle_density * H * W)` obstacles, named
        `random-{H}x{W}-d{density:.2f}-s{seed}`.

    Raises:
        ValueError: for sizes < 2 or a density outside [0, 0.6).
        TypeError: for a non-integer seed.
    """
    _check_args(height, width, obstacle_density, seed)
    rng = np.random.default_rng(seed)
    target = _target_count(height, width, obstacle_density)
    obstacles = np.zeros(height * width, dtype=bool)
    obstacles[rng.choice(height * width, size=target, replace=False)] = True
    obstacles = obstacles.reshape(height, width)
    _settle(obstacles, target, rng)
    return GridMap(obstacles, name=f"random-{height}x{width}-d{obstacle_density:.2f}-s{seed}")


def empty_map(height: int, width: int) -> GridMap:
    """A map without obstacles.

    Args:
        height: number of rows (>= 2).
        width: number of columns (>= 2).

    Returns:
        The map, named `empty-{H}x{W}`.

    Raises:
        ValueError: for sizes < 2.
    """
    _check_args(height, width, 0.0)
    return GridMap(np.zeros((height, width), dtype=bool), name=f"empty-{height}x{width}")


def _check_integer(name: str, value: int, low: int, high: int, where: str = "") -> None:
    if not isinstance(value, Integral) or isinstance(value, bool) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer from {low} to {high}{where}, got {value!r}")


def maze_map(height: int, width: int, loop_fraction: float, seed: int) -> GridMap:
    """A maze of 1-wide corridors with loops (module docstring).

    Args:
        height: number of rows (>= 2).
        width: number of columns (>= 2).
        loop_fraction: share, in [0, 1], of the walls between maze cells that the spanning tree
            leaves closed and that are opened anyway.
        seed: the random seed; the same arguments always give the same map.

    Returns:
        The map, named `maze-{H}x{W}-l{loop_fraction:.2f}-s{seed}`.

    Raises:
        ValueError: for sizes < 2 or a loop fraction outside [0, 1].
        TypeError: for a non-integer seed.
    """
    _check_args(height, width, 0.0, seed)
    if (
        not isinstance(loop_fraction, Real)
        or isinstance(loop_fraction, bool)
        or not 0.0 <= float(loop_fraction) <= 1.0
    ):
        raise ValueError(f"maze_loop_fraction must be a number in [0, 1], got {loop_fraction!r}")
    rng = np.random.default_rng(seed)
    ch, cw = (height + 1) // 2, (width + 1) // 2  # maze cells per column and per row
    node = np.arange(ch * cw).reshape(ch, cw)
    # Edges between maze cells: (node a, node b, wall row, wall col), across then down.
    i, j = np.indices((ch, cw - 1))
    across = np.stack([node[:, :-1].ravel(), node[:, 1:].ravel(), 2 * i.ravel(), 2 * j.ravel() + 1])
    i, j = np.indices((ch - 1, cw))
    down = np.stack([node[:-1].ravel(), node[1:].ravel(), 2 * i.ravel() + 1, 2 * j.ravel()])
    a, b, wall_r, wall_c = np.concatenate([across, down], axis=1)
    obstacles = np.ones((height, width), dtype=bool)
    obstacles[::2, ::2] = False
    if a.size:
        # Weights in [1, 2): csgraph reads a zero weight as a missing edge.
        weights = 1.0 + rng.random(a.size)
        graph = sparse.coo_matrix((weights, (a, b)), shape=(node.size, node.size)).tocsr()
        tree = csgraph.minimum_spanning_tree(graph).tocoo()
        # An edge is in the tree when its (low node, high node) key is among the tree's keys.
        keys = np.minimum(a, b) * node.size + np.maximum(a, b)
        tree_keys = np.minimum(tree.row, tree.col) * node.size + np.maximum(tree.row, tree.col)
        opened = np.isin(keys, tree_keys)
        closed = np.flatnonzero(~opened)
        extra = round(float(loop_fraction) * closed.size)
        opened[rng.choice(closed, size=extra, replace=False)] = True
        obstacles[wall_r[opened], wall_c[opened]] = False
    return GridMap(obstacles, name=f"maze-{height}x{width}-l{float(loop_fraction):.2f}-s{seed}")


def _room_bands(side: int, room_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall positions along one side, and each cell's band index (rooms numbered along it)."""
    walls = np.arange(room_size, side - 1, room_size + 1)
    band = np.searchsorted(walls, np.arange(side), side="left")
    return walls, band, np.isin(np.arange(side), walls)


def rooms_map(height: int, width: int, room_size: int, doors_per_wall: int, seed: int) -> GridMap:
    """Square rooms separated by 1-thick walls with doors (module docstring).

    Args:
        height: number of rows (>= 2).
        width: number of columns (>= 2).
        room_size: free cells along each side of a room, from 2 up to `max(H, W) - 2` (at least
            one wall).
        doors_per_wall: 1-wide doors in each wall between two neighbouring rooms (>= 1; a wall
            shorter than that is opened along its whole length).
        seed: the random seed; the same arguments always give the same map.

    Returns:
        The map, named `rooms-{H}x{W}-r{room_size}-d{doors_per_wall}-s{seed}`.

    Raises:
        ValueError: for sizes < 2, a room size outside its range or fewer than one door.
        TypeError: for a non-integer seed.
    """
    _check_args(height, width, 0.0, seed)
    largest = max(height, width) - 2
    if largest < MIN_ROOM_SIZE:
        raise ValueError(
            f"map_generator rooms needs a side of at least {MIN_ROOM_SIZE + 2} cells for one "
            f"wall, got {height} x {width}"
        )
    where = f" on a {height} x {width} map"
    _check_integer("room_size", room_size, MIN_ROOM_SIZE, largest, where)
    _check_integer("doors_per_wall", doors_per_wall, 1, MAX_DOORS_PER_WALL)
    rng = np.random.default_rng(seed)
    wall_rows, row_band, is_wall_row = _room_bands(height, room_size)
    wall_cols, col_band, is_wall_col = _room_bands(width, room_size)
    obstacles = np.zeros((height, width), dtype=bool)
    obstacles[wall_rows, :] = True
    obstacles[:, wall_cols] = True
    # Door candidates: wall cells off the crossings. A cell of wall row k (between row bands k
    # and k + 1) joins the rooms above and below it; its wall segment is (k, its column band).
    rr, cc = np.nonzero(obstacles & ~(is_wall_row[:, None] & is_wall_col[None, :]))
    horizontal = is_wall_row[rr]
    n_bands = max(row_band.max(), col_band.max()) + 1
    segment = np.where(
        horizontal,
        row_band[rr] * n_bands + col_band[cc],
        n_bands * n_bands + col_band[cc] * n_bands + row_band[rr],
    )
    # The `doors_per_wall` lowest random keys of each segment become doors.
    order = np.lexsort((rng.random(rr.size), segment))
    sorted_seg = segment[order]
    first = np.searchsorted(sorted_seg, sorted_seg, side="left")
    rank = np.arange(order.size) - first
    door = order[rank < doors_per_wall]
    obstacles[rr[door], cc[door]] = False
    return GridMap(obstacles, name=f"rooms-{height}x{width}-r{room_size}-d{doors_per_wall}-s{seed}")


def generate_map(
    generator: str,
    height: int,
    width: int,
    obstacle_density: float,
    seed: int,
    *,
    loop_fraction: float = 0.1,
    room_size: int = 7,
    doors_per_wall: int = 1,
) -> GridMap:
    """Builds a map with the named generator.

    Args:
        generator: one of `MAP_GENERATORS`: "warehouse", "random", "empty" (which ignores the
            density and seed, though they are still validated), "maze" or "rooms" (which ignore
            the density).
        height: number of rows (>= 2).
        width: number of columns (>= 2).
        obstacle_density: share of obstacle cells, in [0, 0.6).
        seed: the random seed.
        loop_fraction: `maze_map`'s share of extra opened walls (env `maze_loop_fraction`).
        room_size: `rooms_map`'s room side (env `room_size`).
        doors_per_wall: `rooms_map`'s doors per wall (env `doors_per_wall`).

    Returns:
        The generated map.

    Raises:
        ValueError: for an unknown generator, sizes < 2, a density outside [0, 0.6) or a
            family parameter out of its range.
        TypeError: for a non-integer seed.
    """
    if generator not in MAP_GENERATORS:
        raise ValueError(
            f"unknown map_generator {generator!r}; allowed: {', '.join(MAP_GENERATORS)}"
        )
    _check_args(height, width, obstacle_density, seed)
    key = (generator, height, width, obstacle_density, seed)
    key += (loop_fraction, room_size, doors_per_wall)
    grid_map = _GENERATED.get(key)
    if grid_map is None:
        if len(_GENERATED) >= _GENERATED_MAX:
            _GENERATED.pop(next(iter(_GENERATED)))
        grid_map = _GENERATED[key] = _generate(*key)
    return grid_map


# Maps generated in this process, oldest first: a map is a function of its arguments and a
# `GridMap` is immutable, so worlds on the same map (episode_sampling draws a map for each of many
# team sizes; evaluation runs a batch of worlds) share one, with its cached move tables, instead of
# each generating it again (0.4 of the 1.0 ms a world takes to build on a known crowded I map).
_GENERATED: dict[tuple, GridMap] = {}
_GENERATED_MAX = 64


def _generate(
    generator: str,
    height: int,
    width: int,
    obstacle_density: float,
    seed: int,
    loop_fraction: float,
    room_size: int,
    doors_per_wall: int,
) -> GridMap:
    """`generate_map` without the memo (arguments checked)."""
    if generator == "warehouse":
        return warehouse_map(height, width, obstacle_density, seed)
    if generator == "random":
        return random_map(height, width, obstacle_density, seed)
    if generator == "maze":
        return maze_map(height, width, loop_fraction, seed)
    if generator == "rooms":
        return rooms_map(height, width, room_size, doors_per_wall, seed)
    return empty_map(height, width)
