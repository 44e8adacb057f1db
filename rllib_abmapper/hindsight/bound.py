"""The single-agent hindsight bound: could each agent, alone, have reached its goal in time?

Each agent plans on its own against the dynamic obstacles recorded in an episode
(`recording.EpisodeRecord`), with full knowledge of where they will be, ignoring every other
agent, within its own step budget, under the world's rules (`space_time`). The share of agents
that can reach their goal bounds what any team of agents could achieve in that episode, up to the
obstacles' reactions to the agents (`recording`): an estimate, not a proof. Every agent the
recording policy brought home is reachable here (its own trajectory is such a plan), so the bound
is never below that policy's success rate on the same episode.

All agents search at once: agent `i` is bit `i` of a `(H*W, ceil(N / 8))` byte array of
reachable cells, and each time step is one `SpaceTimeMoves.step` for every agent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rllib_abmapper.hindsight.recording import EpisodeRecord
from rllib_abmapper.hindsight.space_time import Occupancy, SpaceTimeMoves


@dataclass(frozen=True)
class BoundResult:
    """What each agent alone could do.

    Attributes:
        reached: `(N,)` bool, the agent can reach its goal within its budget.
        arrival: `(N,)` int64, its earliest arrival step (-1 where it cannot arrive in time).
    """

    reached: np.ndarray
    arrival: np.ndarray

    @property
    def success_rate(self) -> float:
        """Share of agents that can reach their goal."""
        return float(self.reached.mean())


def hindsight_bound(
    record: EpisodeRecord, moves: SpaceTimeMoves, obstacles: Occupancy | None = None
) -> BoundResult:
    """Earliest arrivals of every agent alone against the recorded obstacles.

    Args:
        record: the episode.
        moves: the map's move table.
        obstacles: the record's obstacle occupancy, if already built
            (`Occupancy.of_trajectories(record.obstacle_cells, grid_map)`).
    """
    gm = moves.grid_map
    if obstacles is None:
        obstacles = Occupancy.of_trajectories(record.obstacle_cells, gm)
    n = record.starts.size
    agents = np.arange(n)
    byte, bit = agents >> 3, (agents & 7).astype(np.uint8)
    reach = np.zeros((gm.num_cells, (n + 7) // 8), dtype=np.uint8)
    np.bitwise_or.at(reach, (record.starts, byte), np.left_shift(np.uint8(1), bit))
    arrival = np.full(n, -1, dtype=np.int64)
    for t in range(1, int(record.budgets.max()) + 1):
        reach = moves.step(reach, obstacles.held[t - 1], obstacles.held[t], obstacles.crossing[t])
        there = ((reach[record.goals, byte] >> bit) & 1).astype(bool)
        arrival[there & (arrival < 0) & (t <= record.budgets)] = t
        if (arrival >= 0).all():
            break
    return BoundResult(reached=arrival >= 0, arrival=arrival)
