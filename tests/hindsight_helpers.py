"""Hand-made episode records on small maps, and a plain search to check the planners against."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from hypothesis import strategies as st

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.hindsight.recording import EpisodeRecord


def grid(ascii_map: str) -> GridMap:
    """A map from ASCII art (`#` static obstacle)."""
    rows = ascii_map.strip().splitlines()
    return GridMap(np.array([[ch == "#" for ch in row] for row in rows]))


def flat(gm: GridMap, cells: Sequence[Sequence[int]]) -> np.ndarray:
    """`(K, 2)` rows/cols -> `(K,)` flat cells."""
    arr = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return arr[:, 0] * gm.width + arr[:, 1]


def record(
    gm: GridMap,
    starts: np.ndarray,
    goals: np.ndarray,
    budgets: Sequence[int],
    obstacle_cells: np.ndarray,
    finished_block: bool = True,
) -> EpisodeRecord:
    """A record with the given tasks and `(T + 1, M)` obstacle cells (`T = max(budgets)`)."""
    budgets = np.asarray(budgets, dtype=np.int64)
    rows, cols = gm.cell_rows, gm.cell_cols
    distance = np.maximum(np.abs(rows[starts] - rows[goals]), np.abs(cols[starts] - cols[goals]))
    horizon = int(budgets.max())
    assert obstacle_cells.shape[0] == horizon + 1
    return EpisodeRecord(
        seed=0,
        starts=np.asarray(starts, dtype=np.int64),
        goals=np.asarray(goals, dtype=np.int64),
        distances=distance,
        budgets=budgets,
        obstacle_cells=np.asarray(obstacle_cells, dtype=np.int64).reshape(horizon + 1, -1),
        agent_cells=np.repeat(np.asarray(starts)[None], horizon + 1, axis=0),
        arrival=np.full(len(starts), -1),
        episode_length=0,
        finished_block=finished_block,
        metrics={},
    )


def _diagonal_cells(a: int, b: int, width: int) -> set[int] | None:
    """The 2x2 block a diagonal move a -> b cuts, or None for other moves."""
    (ar, ac), (br, bc) = divmod(a, width), divmod(b, width)
    if abs(ar - br) != 1 or abs(ac - bc) != 1:
        return None
    r, c = min(ar, br), min(ac, bc)
    return {r * width + c, r * width + c + 1, (r + 1) * width + c, (r + 1) * width + c + 1}


def crosses(a: int, b: int, c: int, d: int, width: int) -> bool:
    """Whether diagonal moves a -> b and c -> d pass through each other (same block, other cells)."""
    first, second = _diagonal_cells(a, b, width), _diagonal_cells(c, d, width)
    return first is not None and first == second and not {a, b} & {c, d}


def earliest_arrival(
    gm: GridMap, neighbours: np.ndarray, obstacles: np.ndarray, start: int, goal: int, budget: int
) -> int:
    """Earliest arrival of one agent against `(T + 1, M)` obstacle cells, one state at a time.

    The rules written out move by move: no entering a cell an obstacle holds before or after the
    step, no staying on or leaving a cell an obstacle enters, no crossing an obstacle's diagonal.
    """
    frontier = {start}
    for t in range(1, budget + 1):
        before, now = set(obstacles[t - 1].tolist()), set(obstacles[t].tolist())
        moves = list(zip(obstacles[t - 1].tolist(), obstacles[t].tolist(), strict=True))
        nxt = set()
        for a in frontier:
            if a in now:
                continue
            for b in neighbours[a].tolist():
                if b < 0 or b in before or b in now:
                    continue
                if any(crosses(a, b, c, d, gm.width) for c, d in moves):
                    continue
                nxt.add(b)
        if goal in nxt:
            return t
        frontier = nxt
    return -1


def random_walks(
    rng: np.random.Generator, neighbours: np.ndarray, starts: np.ndarray, steps: int
) -> np.ndarray:
    """`(steps + 1, K)` random walks over the neighbour table (stays included)."""
    cells = [np.asarray(starts, dtype=np.int64)]
    for _ in range(steps):
        options = neighbours[cells[-1]]
        pick = rng.integers(0, options.shape[1], size=options.shape[0])
        nxt = options[np.arange(options.shape[0]), pick]
        cells.append(np.where(nxt >= 0, nxt, cells[-1]))
    return np.stack(cells)


@st.composite
def small_records(draw, max_agents: int = 4, vary_finish: bool = False):
    """Random maps (3-6 x 3-6, 4- or 8-connected, corners cut or not), agents with budgets 1-12,
    obstacles on random walks.

    Draws `(grid_map, neighbours, record)`; with `vary_finish` finished agents may vanish.
    """
    height, width = draw(st.integers(3, 6)), draw(st.integers(3, 6))
    seed = draw(st.integers(0, 2**31))
    connectivity = draw(st.sampled_from([4, 8]))
    rng = np.random.default_rng(seed)
    static = rng.random((height, width)) < 0.2
    free = np.flatnonzero(~static.ravel())
    if free.size < 3:
        static[:] = False
        free = np.arange(height * width)
    gm = GridMap(static)
    neighbours = gm.neighbours(connectivity, draw(st.sampled_from(["cut", "forbid"])))
    n = draw(st.integers(1, min(max_agents, free.size // 2)))
    cells = rng.choice(free, size=2 * n, replace=False)
    starts, goals = cells[:n], cells[n:]
    budgets = rng.integers(1, 13, size=n)
    m = draw(st.integers(0, 4))
    left = np.setdiff1d(free, starts)
    obstacle_starts = rng.choice(left, size=min(m, left.size), replace=False)
    walks = random_walks(rng, neighbours, obstacle_starts, int(budgets.max()))
    block = not (vary_finish and draw(st.booleans()))
    return gm, neighbours, record(gm, starts, goals, budgets, walks, finished_block=block)
