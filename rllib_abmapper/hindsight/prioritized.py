"""A centralized reference with hindsight: prioritized space-time planning of all agents.

The agents are planned one after the other against the dynamic obstacles recorded in an episode
(`recording`) and against every agent planned before them, under the world's rules
(`space_time`): an agent's plan avoids the cells earlier agents hold at each step and at the
step before, their diagonal moves, and the cells they finish on, for good once they finished
(with `finished_agents: block`). The start cells of agents not planned yet are held for good
too, since nobody knows yet when they leave, so every joint plan is free of conflicts.

Order: shortest first (ascending start-goal distance, then agent index). Budgets are
`budget_factor` times that distance, so this is also least slack first. An agent that finds no
arrival within its budget is put back, and the agents put back are tried again, in the same order,
after the others: an agent planned later may have left the start cell that blocked it. When a
round brings no new arrival, each agent left over gets the plan that stays clear of everything
longest (its whole budget if it can, then it times out), ending on the cell closest to its goal;
an agent that cannot stay clear that long is *stranded* where its plan ends: the recorded
obstacles would walk over it (in the world they walk around it).

While some agent does not arrive, `restarts` more orders are tried, uniformly random ones drawn
from the episode's seed (prioritized planning with random restarts), and the joint plan with
the most arrivals is kept (the earliest tried among equals). On tuning episodes (crowded I and
II, maps 0-2, 60 episodes each) 4 random restarts added 0.2 and 1.3 points over shortest first
alone, 8 added 1.5 on crowded II; longest first lost 2-3 points.

Each plan is a breadth-first search over time (`SpaceTimeMoves.step` per step, all cells at
once) and a walk back through the reachable sets, so it arrives as early as possible. An agent
never enters its goal before it can stay there: entering it finishes the agent.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rllib_abmapper.hindsight.recording import EpisodeRecord
from rllib_abmapper.hindsight.space_time import Occupancy, SpaceTimeMoves


@dataclass(frozen=True)
class JointPlan:
    """The planned agents of one episode.

    Attributes:
        paths: `(T + 1, N)` flat cell of every agent at every time; after its plan ends an agent
            stands on its last cell.
        ends: `(N,)` the step each agent's plan ends: its arrival, its budget (timed out), or
            earlier (stranded).
        reached: `(N,)` bool, the agent arrives at its goal within its budget.
        stranded: `(N,)` bool, the plan ends before the budget without arriving.
        order: `(N,)` agent indices in the order they were first planned.
        rounds: how many rounds of planning it took (1 when nobody was put back).
        orders_tried: how many orders were planned (1 + the restarts used).
        first_order_reached: `(N,)` bool, the arrivals of the shortest-first order alone.
    """

    paths: np.ndarray
    ends: np.ndarray
    reached: np.ndarray
    stranded: np.ndarray
    order: np.ndarray
    rounds: int
    orders_tried: int = 1
    first_order_reached: np.ndarray | None = None

    @property
    def success_rate(self) -> float:
        """Share of agents that arrive."""
        return float(self.reached.mean())


class _Planner:
    """The reservations of one episode and the search of one agent against them."""

    def __init__(
        self,
        record: EpisodeRecord,
        moves: SpaceTimeMoves,
        goal_distance: np.ndarray,
        obstacles: Occupancy,
    ):
        self.record, self.moves, self.goal_distance = record, moves, goal_distance
        cells = moves.num_cells
        # Obstacles and planned agents alike: no step of a plan may conflict with either.
        self.units = Occupancy(obstacles.held.copy(), obstacles.crossing.copy())
        # Last time a planned agent holds each cell (the horizon T where one finished on it).
        self.last_use = np.full(cells, -1, dtype=np.int64)
        self.unplanned = np.zeros(cells, dtype=bool)
        self.unplanned[record.starts] = True
        n, horizon = record.starts.size, record.horizon
        self.paths = np.empty((horizon + 1, n), dtype=np.int64)
        self.ends = np.full(n, -1, dtype=np.int64)

    def plan(self, agent: int, arrive: bool) -> bool:
        """Plans `agent` and reserves its plan; with `arrive`, only a plan that arrives.

        Returns:
            Whether a plan was made (always, without `arrive`).
        """
        rec, moves = self.record, self.moves
        goal, budget = int(rec.goals[agent]), int(rec.budgets[agent])
        self.unplanned[rec.starts[agent]] = False
        reach = np.zeros(moves.num_cells, dtype=bool)
        reach[rec.starts[agent]] = True
        layers = [reach]
        held = self.units.held
        for t in range(1, budget + 1):
            reach = moves.step(
                reach,
                held[t - 1] | self.unplanned,
                held[t] | self.unplanned,
                self.units.crossing[t],
            )
            can_stay = bool(reach[goal]) and (self.last_use[goal] < t or not rec.finished_block)
            reach[goal] = False  # entering the goal finishes the agent: only to stay there
            layers.append(reach)
            if arrive and can_stay:
                self._reserve(agent, self._walk_back(layers, goal))
                return True
            if not reach.any():
                break
        if arrive:
            self.unplanned[rec.starts[agent]] = True
            return False
        # Stay clear as long as possible, on a cell nobody planned needs afterwards.
        for t in range(len(layers) - 1, -1, -1):
            ok = layers[t] & ((self.last_use < t) | (not rec.finished_block))
            if ok.any():
                cells = np.flatnonzero(ok)
                end = int(cells[np.argmin(self.goal_distance[agent, cells])])
                self._reserve(agent, self._walk_back(layers[: t + 1], end))
                return True
        raise AssertionError("unreachable: an agent's own start is always left to it")

    def _walk_back(self, layers: list[np.ndarray], end: int) -> np.ndarray:
        """The path through the reachable sets `layers[0..t]` that ends on `end` at `t`."""
        moves, held, crossing = self.moves, self.units.held, self.units.crossing
        path = np.empty(len(layers), dtype=np.int64)
        path[-1] = end
        for t in range(len(layers) - 1, 0, -1):
            b = path[t]
            come_from = moves.pred[b]
            padded = np.append(layers[t - 1], False)
            ok = padded[come_from] & ~crossing[t][moves.cross_index[b]]
            ok &= ~np.append(held[t] | self.unplanned, True)[come_from]
            path[t - 1] = come_from[np.flatnonzero(ok)[0]]
        return path

    def _reserve(self, agent: int, path: np.ndarray) -> None:
        """Records `path` (times `0..end`) as the agent's plan; later plans avoid it."""
        rec, gm = self.record, self.moves.grid_map
        end = path.size - 1
        full = np.concatenate([path, np.full(rec.horizon - end, path[-1])])
        self.paths[:, agent], self.ends[agent] = full, end
        kept = full if rec.finished_block else path  # a vanishing agent frees its last cell
        self.units.add(kept, gm)
        np.maximum.at(self.last_use, kept, np.arange(kept.size))


def prioritized_plans(
    record: EpisodeRecord,
    moves: SpaceTimeMoves,
    goal_distance: np.ndarray,
    obstacles: Occupancy | None = None,
    restarts: int = 4,
) -> JointPlan:
    """Plans all agents of an episode one after the other, in up to `1 + restarts` orders.

    Args:
        record: the episode.
        moves: the map's move table.
        goal_distance: `(N, H*W)` shortest-path distance from every cell to each agent's goal
            (picks where an agent that cannot arrive ends).
        obstacles: the record's obstacle occupancy, if already built.
        restarts: random orders tried after shortest first while some agent does not arrive.

    Returns:
        The joint plan with the most arrivals (module docstring).
    """
    if obstacles is None:
        obstacles = Occupancy.of_trajectories(record.obstacle_cells, moves.grid_map)
    n = record.starts.size
    best = first = plan_in_order(
        record, moves, goal_distance, obstacles, np.lexsort((np.arange(n), record.distances))
    )
    rng = np.random.default_rng(record.seed)
    tried = 1
    while tried <= restarts and not best.reached.all():
        plan = plan_in_order(record, moves, goal_distance, obstacles, rng.permutation(n))
        tried += 1
        if plan.reached.sum() > best.reached.sum():
            best = plan
    return replace(best, orders_tried=tried, first_order_reached=first.reached)


def plan_in_order(
    record: EpisodeRecord,
    moves: SpaceTimeMoves,
    goal_distance: np.ndarray,
    obstacles: Occupancy,
    order: np.ndarray,
) -> JointPlan:
    """Plans all agents one after the other in `order` (`(N,)` agent indices; module docstring)."""
    planner = _Planner(record, moves, goal_distance, obstacles)
    n = record.starts.size
    left, rounds = [int(i) for i in order], 0
    while left:
        rounds += 1
        put_back = [i for i in left if not planner.plan(i, arrive=True)]
        if len(put_back) == len(left):
            break
        left = put_back
    reached = np.ones(n, dtype=bool)
    reached[left] = False
    for i in left:
        planner.plan(i, arrive=False)
    stranded = ~reached & (planner.ends < record.budgets)
    return JointPlan(planner.paths, planner.ends, reached, stranded, order, rounds)
