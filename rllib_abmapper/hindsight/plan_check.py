"""A direct rule check of a joint plan against itself and the recorded obstacles.

The world cannot be scripted with recorded obstacle moves (its obstacles decide their own moves
each step), so plans are not replayed in a `GridWorld`; instead this module checks them against
the world's rules, written out again step by step over all agents and obstacles at once, apart
from the search that made them (`prioritized`):

* every step of every agent is a move of the world's neighbour table, or a stay;
* agents: no two on one cell, none enters a cell another held at the step before, no two
  diagonals cross; an agent whose plan has ended stands on its last cell (with
  `finished_agents: vanish` it has left the grid);
* agents and obstacles, up to the end of each agent's plan: neither enters a cell the other
  holds before or after the step, no diagonals cross;
* an agent counted as arrived is on its goal at the end of its plan, within its budget, and was
  not on it before (entering the goal finishes an agent).
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.move_conflicts import crossed, crossing_keys
from rllib_abmapper.hindsight.recording import EpisodeRecord

#: Violations listed at most; the count is always complete.
MAX_LISTED = 5


def check_plan(
    record: EpisodeRecord,
    paths: np.ndarray,
    ends: np.ndarray,
    reached: np.ndarray,
    grid_map: GridMap,
    neighbours: np.ndarray,
) -> tuple[int, list[str]]:
    """Counts the rule violations of a joint plan.

    Args:
        record: the episode the plan was made for.
        paths: `(T + 1, N)` flat cell of every agent at every time.
        ends: `(N,)` the step each agent's plan ends.
        reached: `(N,)` bool, the agents the plan says arrive.
        grid_map: the map.
        neighbours: the world's `(H*W, A)` neighbour table.

    Returns:
        The number of violations and a description of the first `MAX_LISTED`.
    """
    found: list[str] = []
    count = 0

    def report(bad: np.ndarray, what: str, t: int) -> None:
        nonlocal count
        agents = np.flatnonzero(bad)
        count += agents.size
        found.extend(f"agent {i} at step {t}: {what}" for i in agents[: MAX_LISTED - len(found)])

    cells, n = grid_map.num_cells, paths.shape[1]
    obstacles = record.obstacle_cells
    report(paths[0] != record.starts, "does not start on its start cell", 0)
    times = np.arange(paths.shape[0])[:, None]
    present = (times <= ends[None]) | record.finished_block  # (T + 1, N) on the grid
    report(_shared(paths[0], present[0], cells), "shares a cell with an agent", 0)
    report(np.isin(paths[0], obstacles[0]), "starts on a dynamic obstacle", 0)
    for t in range(1, paths.shape[0]):
        before, now = paths[t - 1], paths[t]
        planned = t <= ends  # this step belongs to the agent's plan
        report(~(neighbours[before] == now[:, None]).any(axis=1), "makes no legal move", t)
        report(~planned & (now != before) & present[t], "moves after its plan ended", t)
        here = present[t]
        report(_shared(now, here, cells), "shares a cell with an agent", t)
        moved = here & (now != before)
        held_before = np.zeros(cells + 1, dtype=bool)
        # A vanishing agent leaves as it arrives: its goal is free for the next step.
        holding = present[t - 1] & ((t - 1 < ends) | record.finished_block)
        held_before[np.where(holding, before, cells)] = True
        held_before[cells] = False
        report(moved & held_before[now], "enters a cell an agent held at the step before", t)
        keys = np.where(moved, crossing_keys(before, now, grid_map), -1)
        report(crossed(keys, keys, cells), "crosses an agent's diagonal", t)
        # Against the obstacles: both cells of the step, both times.
        obstacle_held = np.zeros(cells, dtype=bool)
        obstacle_held[obstacles[t - 1]] = True
        obstacle_held[obstacles[t]] = True
        meets = obstacle_held[now] | (moved & obstacle_held[before])
        report(planned & meets, "meets a dynamic obstacle", t)
        obstacle_keys = crossing_keys(obstacles[t - 1], obstacles[t], grid_map)
        report(planned & crossed(keys, obstacle_keys, cells), "crosses an obstacle's diagonal", t)
    on_goal = paths == record.goals[None]
    arrived = on_goal[np.minimum(ends, paths.shape[0] - 1), np.arange(n)]
    in_time = arrived & (ends <= record.budgets)
    report(reached & ~in_time, "is counted as arrived but is not", 0)
    report(~reached & in_time, "arrives but is not counted", 0)
    early = (on_goal & (times < ends[None])).any(axis=0)
    report(early, "is on its goal before its plan ends", 0)
    return count, found


def _shared(at: np.ndarray, here: np.ndarray, cells: int) -> np.ndarray:
    """`(N,)` bool: agents present (`here`) on a cell another present agent is on."""
    counts = np.bincount(at[here], minlength=cells)
    return here & (counts[at] > 1)
