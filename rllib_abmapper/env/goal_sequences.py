"""Seeded goal sequences of lifelong tasks: the next goal of an agent that reached one.

With `tasks: lifelong` an agent that reaches its goal gets the next goal of its own sequence at
once (POGEMA's lifelong track; warehouse fleets, where a robot that delivers is sent on). A goal
is a free cell drawn uniformly from the agent's connected component other than the goal just
reached (the cell the agent stands on), so it is reachable and never the current cell. Goals of
different agents may coincide: no agent ever stays on a goal, and keeping them distinct would
make one agent's goals depend on when the others arrive.

Agent `i`'s sequence in an episode is a function of the episode's goal entropy, `i` and its first
goal alone: its uniforms come from its own generator, child `i` of `SeedSequence(entropy)`, so the
same seed gives the same goals whatever the policy does, in whatever order agents arrive, and
whatever the team size (agent 0's goals do not change when agents are added). Each generator
draws `block` uniforms at a time, so a step's new goals are one vectorized lookup and the Python
loop runs only when an agent has used up its block (once per `block` goals); an agent's generator
is created at its first arrival, so agents that never arrive cost nothing.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.grid_map import GridMap

#: Mixed into the episode seed, so the goal streams never replay the world's own generator
#: (`default_rng(seed)`) or the policies' (`SeedSequence(seed).spawn`).
GOAL_STREAM = 0x6C1F


class GoalSequences:
    """Each agent's next goals on one map, for one episode at a time.

    Args:
        grid_map: the static map.
        components: `(H*W,)` component label of each free cell, -1 on obstacles
            (`GridMap.components`).
        block: uniforms each agent's generator draws at a time.
    """

    def __init__(self, grid_map: GridMap, components: np.ndarray, block: int = 32):
        free = grid_map.free_cells
        labels = components[free]
        order = np.argsort(labels, kind="stable")
        #: Free cells grouped by component; component c holds `cells[start[c]:start[c] + size[c]]`.
        self._cells = free[order]
        self._size = np.bincount(labels, minlength=int(labels.max(initial=-1)) + 1)
        self._start = np.concatenate([[0], np.cumsum(self._size)[:-1]])
        self._rank = np.full(grid_map.num_cells, -1, dtype=np.int64)  # cell -> index in _cells
        self._rank[self._cells] = np.arange(self._cells.size)
        self._components = components
        self.block = block

    def reset(self, entropy: int | list[int], num_agents: int) -> None:
        """Starts the sequences of an episode.

        Args:
            entropy: the episode's goal entropy (`SeedSequence` entropy).
            num_agents: `N`.
        """
        self._entropy = entropy
        self._generators: list[np.random.Generator | None] = [None] * num_agents
        self._draws = np.zeros((num_agents, self.block))
        self._cursor = np.full(num_agents, self.block, dtype=np.int64)  # block used up

    def next_goals(self, agents: np.ndarray, reached: np.ndarray) -> np.ndarray:
        """The next goal of each agent that has just reached one.

        Args:
            agents: `(K,)` distinct agent indices.
            reached: `(K,)` flat cells of the goals they reached (where they stand).

        Returns:
            `(K,)` flat cells of their new goals.
        """
        for i in agents[self._cursor[agents] >= self.block]:  # a refill per `block` goals
            generator = self._generators[i]
            if generator is None:
                seq = np.random.SeedSequence(self._entropy, spawn_key=(int(i),))
                generator = self._generators[i] = np.random.default_rng(seq)
            self._draws[i] = generator.random(self.block)
            self._cursor[i] = 0
        u = self._draws[agents, self._cursor[agents]]
        self._cursor[agents] += 1
        component = self._components[reached]
        start, size = self._start[component], self._size[component]
        # Uniform over the component's other cells: draw among size - 1 ranks, skip the own.
        pick = np.minimum((u * (size - 1)).astype(np.int64), size - 2)
        own = self._rank[reached] - start
        pick += pick >= own
        return self._cells[start + pick]
