"""Random starts and goals for an episode, and checks of fixed ones.

Goals are distinct random free cells. With `near_goal` placement each start is a random free cell
within `goal_range` of its goal (Chebyshev box), in the goal's connected component, never on the
own goal, distinct from the other starts. With `centre` placement (the paper's crowded env II) the
starts are drawn from the central region of the map and the goals anywhere reachable.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_map import GridMap

_ROUNDS = 200
_GOAL_REDRAWS = 20


def sample_near_goal(
    rng: np.random.Generator, grid_map: GridMap, components: np.ndarray, n: int, goal_range: int
) -> tuple[np.ndarray, np.ndarray]:
    """`(starts, goals)`, each `(n,)` flat cells, starts within `goal_range` of their goals."""
    free = grid_map.free_cells
    h, w = grid_map.height, grid_map.width
    goals = rng.choice(free, size=n, replace=False)
    starts = np.full(n, -1, dtype=np.int64)
    taken = np.zeros(grid_map.num_cells, dtype=bool)
    blocked = grid_map.obstacles.ravel()
    for _ in range(_GOAL_REDRAWS):
        for _ in range(_ROUNDS):
            pending = np.flatnonzero(starts < 0)
            if pending.size == 0:
                return starts, goals
            gr, gc = np.divmod(goals[pending], w)
            off = rng.integers(-goal_range, goal_range + 1, size=(2, pending.size))
            r, c = gr + off[0], gc + off[1]
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            cand = np.where(inside, r * w + c, 0)
            ok = (
                inside
                & ~blocked[cand]
                & ~taken[cand]
                & (cand != goals[pending])
                & (components[cand] == components[goals[pending]])
            )
            # Two agents drawing the same cell in one round: the first keeps it.
            _, first = np.unique(
                np.where(ok, cand, -1 - np.arange(pending.size)), return_index=True
            )
            unique = np.zeros(pending.size, dtype=bool)
            unique[first] = True
            ok &= unique
            starts[pending[ok]] = cand[ok]
            taken[cand[ok]] = True
        # Goals whose neighbourhood is full: draw them again among the unused free cells.
        pending = np.flatnonzero(starts < 0)
        unused = np.setdiff1d(free, goals)
        if unused.size < pending.size:
            break
        goals[pending] = rng.choice(unused, size=pending.size, replace=False)
    raise ConfigError(
        f"env_config.goal_range: found no free start within {goal_range} cells of the goal for "
        f"{int((starts < 0).sum())} of {n} agents on map {grid_map.name!r}; increase goal_range or "
        "lower num_agents"
    )


def sample_centre(
    rng: np.random.Generator,
    grid_map: GridMap,
    components: np.ndarray,
    n: int,
    centre_fraction: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`(starts, goals)` with starts clustered in the central `centre_fraction` of each side."""
    h, w = grid_map.height, grid_map.width
    rows, cols = np.divmod(grid_map.free_cells, w)
    half_h, half_w = centre_fraction * h / 2, centre_fraction * w / 2
    central = (np.abs(rows + 0.5 - h / 2) <= half_h) & (np.abs(cols + 0.5 - w / 2) <= half_w)
    pool = grid_map.free_cells[central]
    if pool.size < n:
        raise ConfigError(
            f"env_config.centre_fraction: the central region ({centre_fraction} of each side) has "
            f"{pool.size} free cells for {n} agents; raise centre_fraction or lower num_agents"
        )
    starts = rng.choice(pool, size=n, replace=False)
    goals = rng.choice(grid_map.free_cells, size=n, replace=False)
    for _ in range(_ROUNDS):
        bad = np.flatnonzero((goals == starts) | (components[goals] != components[starts]))
        if bad.size == 0:
            return starts, goals
        # Redraw the bad goals among the cells no good goal uses (their own included), so
        # goals stay distinct even on a nearly full map.
        pool = np.setdiff1d(grid_map.free_cells, np.delete(goals, bad))
        goals[bad] = rng.choice(pool, size=bad.size, replace=False)
    raise ConfigError(
        f"env_config.num_agents: could not give {n} agents distinct reachable goals on map "
        f"{grid_map.name!r}"
    )


def check_fixed_tasks(
    grid_map: GridMap, components: np.ndarray, starts: np.ndarray, goals: np.ndarray, n: int
) -> None:
    """Raises ConfigError unless fixed `(n,)` starts and goals form a feasible task set."""
    for name, cells in (("starts", starts), ("goals", goals)):
        if cells.shape != (n,):
            raise ConfigError(f"{name}: expected {n} cells (num_agents), got {cells.shape[0]}")
        if ((cells < 0) | (cells >= grid_map.num_cells)).any():
            raise ConfigError(f"{name}: cells outside the {grid_map.height}x{grid_map.width} map")
        on_obstacle = np.flatnonzero(grid_map.obstacles.ravel()[cells])
        if on_obstacle.size:
            k = int(on_obstacle[0])
            raise ConfigError(
                f"{name}: agent {k}'s cell {divmod(int(cells[k]), grid_map.width)} is a static "
                "obstacle"
            )
        if np.unique(cells).size != n:
            raise ConfigError(f"{name}: two agents share a cell; {name} must be distinct")
    same = np.flatnonzero(starts == goals)
    if same.size:
        raise ConfigError(f"goals: agent {int(same[0])} starts on its own goal")
    cut = np.flatnonzero(components[starts] != components[goals])
    if cut.size:
        k = int(cut[0])
        raise ConfigError(
            f"goals: agent {k}'s goal {divmod(int(goals[k]), grid_map.width)} is unreachable from "
            f"its start {divmod(int(starts[k]), grid_map.width)}"
        )
