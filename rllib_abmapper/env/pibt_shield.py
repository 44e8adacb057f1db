"""A PIBT collision shield: every agent's preferred moves, settled by priority without conflicts.

Priority Inheritance with Backtracking (Okumura et al., AIJ 2022) lets agents choose in priority
order, each taking its most preferred cell that no agent before it took; an agent that wants a
cell another agent stands on lends that agent its priority, and the other agent must move away.
As a shield around a policy (CS-PIBT, Veerapaneni et al., ICAPS 2024) the candidate order is the
policy's: its action preferences.

The rules of this world change two things. No unit may enter a cell held at the previous step,
so an agent's own cell is always a conflict-free choice (nobody else can enter it) and an agent
never follows another into the cell it leaves: the pushed agent moves away *this* step so that
the pusher can enter at the next one, and the pusher meanwhile takes its best free choice. There
is no backtracking, since staying never fails. Dynamic obstacles never step back, so only the
agent can give way to one: `obstacle_pushes` marks the agents an obstacle that stood points at,
and callers pass them as `must_move`.

The settling is vectorized: serial dictatorship in priority order equals rounds in which every
agent whose higher-priority neighbours (cells within two moves, the only agents it can conflict
with) have all chosen chooses at once; agents of one round are more than two moves apart, so
their choices never conflict (a few rounds per step instead of a loop over agents).
"""

from __future__ import annotations

from functools import lru_cache
from itertools import pairwise

import numpy as np

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.move_conflicts import crossing_keys

__all__ = ["obstacle_pushes", "pibt_actions", "slack_priority"]

#: Stands for "less preferred than any finite preference" (a stay that is the last resort).
_LAST = np.finfo(np.float64).min


def slack_priority(
    budget_left: np.ndarray, remaining: np.ndarray, uniforms: np.ndarray
) -> np.ndarray:
    """`(N,)` priorities: the less slack an agent has, the higher; ties broken at random.

    Args:
        budget_left: `(N,)` steps each agent has left before it times out.
        remaining: `(N,)` moves left on each agent's route.
        uniforms: `(N,)` draws in [0, 1), drawn anew each step.

    Returns:
        `(N,)` float64, `remaining - budget_left + uniforms` (slack is an integer, so the draw
        only orders agents of equal slack).
    """
    slack = np.asarray(budget_left, dtype=np.float64) - np.asarray(remaining, dtype=np.float64)
    return uniforms - slack


def obstacle_pushes(
    cells: np.ndarray,
    obstacle_cells: np.ndarray,
    obstacle_trail: np.ndarray,
    grid_map: GridMap,
) -> np.ndarray:
    """`(N,)` bool: agents standing where an obstacle that stood last step is headed.

    An obstacle waits behind an agent in its way (blind ones up to their patience) and never
    steps back, so in an aisle only the agent can clear the way; the heading is the obstacle's
    last move within the trail.

    Args:
        cells: `(N,)` flat cells of the agents.
        obstacle_cells: `(M,)` flat cells of the obstacles now.
        obstacle_trail: `(T, M)` their cells in the last `T` steps, row 0 the latest.
        grid_map: the map.
    """
    pushed = np.zeros(len(cells), dtype=bool)
    if len(obstacle_trail) == 0 or len(obstacle_cells) == 0:
        return pushed
    rows, cols = grid_map.cell_rows, grid_map.cell_cols
    stood = obstacle_cells == obstacle_trail[0]
    path = np.concatenate([np.asarray(obstacle_cells)[None], obstacle_trail])  # (T + 1, M)
    heading = np.zeros((2, len(obstacle_cells)), dtype=np.int64)
    found = np.zeros(len(obstacle_cells), dtype=bool)
    for later, earlier in pairwise(path):  # T steps, not agents
        moved = ~found & (later != earlier)
        heading[0] = np.where(moved, rows[later] - rows[earlier], heading[0])
        heading[1] = np.where(moved, cols[later] - cols[earlier], heading[1])
        found |= moved
    r, c = rows[obstacle_cells] + heading[0], cols[obstacle_cells] + heading[1]
    inside = stood & found & (r >= 0) & (r < grid_map.height) & (c >= 0) & (c < grid_map.width)
    pointed = np.zeros(grid_map.num_cells, dtype=bool)
    pointed[(r * grid_map.width + c)[inside]] = True
    return pointed[cells]


@lru_cache(maxsize=16)
def _near_cells(grid_map: GridMap) -> np.ndarray:
    """`(H*W, 24)` the cells within two king moves of each cell (-1 off the map)."""
    offsets = np.array([(dr, dc) for dr in range(-2, 3) for dc in range(-2, 3) if dr or dc])
    r = grid_map.cell_rows[:, None] + offsets[None, :, 0]
    c = grid_map.cell_cols[:, None] + offsets[None, :, 1]
    inside = (r >= 0) & (r < grid_map.height) & (c >= 0) & (c < grid_map.width)
    return np.where(inside, r * grid_map.width + c, -1)


def pibt_actions(
    cells: np.ndarray,
    preferences: np.ndarray,
    priority: np.ndarray,
    neighbours: np.ndarray,
    grid_map: GridMap,
    blocked: np.ndarray | None = None,
    acting: np.ndarray | None = None,
    must_move: np.ndarray | None = None,
) -> np.ndarray:
    """One step of the PIBT shield: `(N,)` actions free of conflicts between the agents.

    Every acting agent takes its most preferred move that is free: not into a cell held now (by
    an acting agent, or marked in `blocked`), not into a cell a higher-priority agent takes, not
    crossing the diagonal a higher-priority agent takes. Staying is always free. An agent whose
    most preferred move leads into the cell of a lower-priority acting agent lends it its
    priority (just below its own) and asks it to move away: that agent tries every free move
    before staying, and may in turn push the agent in its way.

    Args:
        cells: `(N,)` flat cells of the agents.
        preferences: `(N, A)` scores per action (column 0 staying), higher preferred; `-inf`
            for moves that must not be taken (a `-inf` stay is taken only when nothing else
            is free). Moves off the map or into static obstacles are refused in any case.
        priority: `(N,)` float, distinct (e.g. `slack_priority`).
        neighbours: `(H*W, A)` table of `GridMap.neighbours` (-1 for a blocked move).
        grid_map: the map.
        blocked: optional `(H*W,)` bool, cells no agent may enter besides the acting agents'
            own: dynamic obstacles, finished agents that stay, predicted obstacle cells. Unlike
            an agent's cell they are never pushed.
        acting: optional `(N,)` bool, the agents that move (others get 0 and hold no cell).
        must_move: optional `(N,)` bool, agents asked to give way (`obstacle_pushes`).

    Returns:
        `(N,)` int64 actions.
    """
    n = len(cells)
    cells = np.asarray(cells, dtype=np.int64)
    acting = np.ones(n, dtype=bool) if acting is None else np.asarray(acting, dtype=bool)
    force = np.zeros(n, dtype=bool) if must_move is None else must_move & acting
    num_cells = grid_map.num_cells
    actions = np.zeros(n, dtype=np.int64)
    movers = np.flatnonzero(acting)
    if movers.size == 0:
        return actions
    here = cells[movers]
    targets = neighbours[here]  # (K, A), column 0 = here
    legal = targets >= 0
    safe = np.where(legal, targets, here[:, None])
    pref = np.where(legal, np.asarray(preferences, dtype=np.float64)[movers], -np.inf)
    pref[:, 0] = np.where(np.isneginf(pref[:, 0]), _LAST, pref[:, 0])
    force = force[movers]

    wall = np.zeros(num_cells, dtype=bool) if blocked is None else np.asarray(blocked, dtype=bool)
    # Local index of the acting agent on each cell (-1 none).
    owner = np.full(num_cells, -1, dtype=np.int64)
    k = movers.size
    owner[here] = np.arange(k)
    desire_ok = legal & ~wall[safe]
    desire_ok[:, 0] = True
    held = owner[safe] >= 0
    held[:, 0] = False  # an agent's own cell is its stay

    # Priority inheritance: keys are ranks; a pushed agent takes the pusher's key less a step
    # smaller than any rank gap, so it chooses right after its pusher.
    key = np.empty(k)
    key[np.argsort(np.asarray(priority, dtype=np.float64)[movers], kind="stable")] = np.arange(k)
    step = 0.5 / k
    rows = np.arange(k)
    for _ in range(k):
        want = np.where(desire_ok, pref, -np.inf)
        want[:, 0] = np.where(force, _LAST, want[:, 0])
        top = want.argmax(1)
        pushed = owner[safe[rows, top]]
        pushing = (top != 0) & (pushed >= 0)
        raised = key.copy()
        np.maximum.at(raised, pushed[pushing], key[pushing] - step)
        changed = raised > key
        if not changed.any():
            break
        key, force = raised, force | changed

    score = np.where(desire_ok & ~held, pref, -np.inf)
    score[:, 0] = np.where(force, _LAST, score[:, 0])
    cross = crossing_keys(np.repeat(here[:, None], targets.shape[1], 1), safe, grid_map)
    cross_partner = np.where(cross >= 0, cross ^ 1, 0)
    # Acting agents within two moves: the only ones an agent can conflict with.
    near = _near_cells(grid_map)[here]
    near = np.where(near >= 0, owner[np.maximum(near, 0)], -1)
    taken = np.zeros(num_cells, dtype=bool)
    taken_cross = np.zeros(2 * num_cells, dtype=bool)
    done = np.zeros(k, dtype=bool)
    choice = np.zeros(k, dtype=np.int64)
    todo = rows
    while todo.size:
        open_key = np.where(done, -np.inf, key)
        nb = near[todo]
        ready = todo[key[todo] > np.where(nb >= 0, open_key[nb], -np.inf).max(1)]
        t = safe[ready]
        free = ~taken[t] & ~((cross[ready] >= 0) & taken_cross[cross_partner[ready]])
        free[:, 0] = True
        pick = np.where(free, score[ready], -np.inf).argmax(1)
        sel = np.arange(ready.size)
        moving = pick != 0
        taken[t[sel, pick][moving]] = True
        ck = cross[ready, pick]
        taken_cross[ck[ck >= 0]] = True
        choice[ready] = pick
        done[ready] = True
        todo = todo[~done[todo]]
    actions[movers] = choice
    return actions
