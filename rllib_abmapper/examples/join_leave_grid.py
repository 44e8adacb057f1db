"""A small PettingZoo `ParallelEnv` whose robots join and leave mid-episode (example env).

Robots appear on a grid at scheduled steps, walk to their own goals and leave the grid when they
arrive, so the set of acting agents changes during an episode: the case `TeamWrapper` pads with
its alive mask. It is written against PettingZoo's parallel API (and passes
`pettingzoo.test.parallel_api_test`), so RLlib runs it through `ParallelPettingZooEnv`.

* Map: `height x width` cells with a seeded share of static obstacles (`obstacle_density`).
* Agents: `robot_0 .. robot_{max_agents-1}`; the first `initial_agents` start at reset, each other
  one joins at a random step before `max_steps // 2` on a free cell, with a goal at most
  `goal_range` steps (Manhattan) away. When every robot on the grid has finished but some are
  still to come, the next one joins at once, so an episode never runs with no robot.
* Observation (per robot): an `(V, V, 3)` uint8 image (`V = 2 * view_radius + 1`, height, width,
  channels last, 0 or 255): static obstacles and off-map cells, other robots, and the goal (on
  its cell when in view, else on the window's border in its direction). Channels-last on purpose:
  it is the layout `TeamWrapper` has to convert.
* Actions: `Discrete(5)`: stay, up, right, down, left. A move off the map, into an obstacle, into
  a cell a robot held before the step, or into a cell another robot also targets fails: the robot
  stays (so robots never swap or overlap).
* Rewards: -0.02 per step, -0.1 more for a failed move, +1 on arrival.
* Ends: a robot on its goal is terminated and leaves; at `max_steps` every robot still present
  is truncated (one that arrives at that step is both). Infos give each robot's `position`
  (row, col).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

#: (drow, dcol) of actions stay, up, right, down, left.
MOVES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)

WAITING, ACTIVE, FINISHED = 0, 1, 2


class JoinLeaveGridEnv(ParallelEnv):
    """Robots that join and leave a grid mid-episode (module docstring).

    Args:
        height: map rows.
        width: map columns.
        max_agents: robots over an episode (`possible_agents`).
        initial_agents: robots present at reset.
        view_radius: observation radius; windows are `2 * view_radius + 1` wide.
        max_steps: episode length limit.
        obstacle_density: share of static obstacle cells.
        goal_range: largest Manhattan distance from a robot's start to its goal.
        map_seed: seed of the obstacle layout (the same map in every episode).
        seed: default seed of the episodes (tasks, join steps).
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "join_leave_grid_v0", "render_modes": []}

    def __init__(
        self,
        height: int = 8,
        width: int = 8,
        max_agents: int = 6,
        initial_agents: int = 3,
        view_radius: int = 2,
        max_steps: int = 40,
        obstacle_density: float = 0.1,
        goal_range: int = 4,
        map_seed: int = 0,
        seed: int | None = None,
    ):
        if not 1 <= initial_agents <= max_agents:
            raise ValueError(
                f"initial_agents: must be in 1..max_agents ({max_agents}), got {initial_agents}"
            )
        if max_steps < 2:
            raise ValueError(f"max_steps: must be >= 2, got {max_steps}")
        self.height, self.width = height, width
        self.max_agents, self.initial_agents = max_agents, initial_agents
        self.radius, self.max_steps, self.goal_range = view_radius, max_steps, goal_range
        self.view = 2 * view_radius + 1
        self.walls = np.random.default_rng(map_seed).random((height, width)) < obstacle_density
        self.free_cells = np.argwhere(~self.walls)
        if len(self.free_cells) < 2 * max_agents:
            raise ValueError(
                f"obstacle_density: {obstacle_density} leaves {len(self.free_cells)} free cells; "
                f"{max_agents} robots need at least {2 * max_agents}"
            )
        # Walls padded by the view radius, so a window never indexes off the array.
        self._padded_walls = np.pad(self.walls, view_radius, constant_values=True)
        self.possible_agents = [f"robot_{i}" for i in range(max_agents)]
        self.agents: list[str] = []
        self._obs_space = gym.spaces.Box(0, 255, (self.view, self.view, 3), np.uint8)
        self._act_space = gym.spaces.Discrete(len(MOVES))
        self._seed = seed
        self.rng = np.random.default_rng(seed)

    def observation_space(self, agent: str) -> gym.Space:
        """The same `Box(0, 255, (V, V, 3), uint8)` object for every robot."""
        return self._obs_space

    def action_space(self, agent: str) -> gym.Space:
        """The same `Discrete(5)` object for every robot."""
        return self._act_space

    # -- episode -----------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts an episode with the first `initial_agents` robots on the grid."""
        del options
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        m = self.max_agents
        self.t = 0
        self.state = np.full(m, WAITING, np.int64)
        self.pos = np.zeros((m, 2), np.int64)
        self.goal = np.zeros((m, 2), np.int64)
        self.join_step = self.rng.integers(1, max(2, self.max_steps // 2), m)
        self.join_step[: self.initial_agents] = 0
        self._join(np.flatnonzero(self.join_step == 0))
        self.agents = self._ids(self.state == ACTIVE)
        present = np.flatnonzero(self.state == ACTIVE)
        return self._observe(present), self._infos(present)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Moves the robots on the grid; robots missing from `actions` stay."""
        m = self.max_agents
        active = self.state == ACTIVE
        action = np.zeros(m, np.int64)
        for agent_id, value in actions.items():
            i = self._index(agent_id)
            if not active[i]:
                raise ValueError(f"actions[{agent_id!r}]: the robot is not on the grid")
            action[i] = int(value)
        if ((action < 0) | (action >= len(MOVES))).any():
            raise ValueError(f"actions: values must be in 0..{len(MOVES) - 1}, got {actions}")

        target = np.where(active[:, None], self.pos + MOVES[action], self.pos)
        inside = (
            (target[:, 0] >= 0)
            & (target[:, 0] < self.height)
            & (target[:, 1] >= 0)
            & (target[:, 1] < self.width)
        )
        target = np.where(inside[:, None], target, self.pos)
        moving = active & inside & (action != 0)
        moving &= ~self.walls[target[:, 0], target[:, 1]]
        cell = target[:, 0] * self.width + target[:, 1]
        held = np.zeros(self.height * self.width, bool)
        held[self.pos[active, 0] * self.width + self.pos[active, 1]] = True
        wanted = np.bincount(cell[moving], minlength=held.size)
        moving &= ~held[cell] & (wanted[cell] == 1)
        failed = active & (action != 0) & ~moving
        self.pos = np.where(moving[:, None], target, self.pos)

        arrived = active & (self.pos == self.goal).all(axis=1)
        rewards = -0.02 - 0.1 * failed + 1.0 * arrived
        self.state[arrived] = FINISHED
        self.t += 1
        over = self.t >= self.max_steps
        waiting = np.flatnonzero(self.state == WAITING)
        joining = waiting[self.join_step[waiting] <= self.t] if not over else waiting[:0]
        if not over and len(waiting) and not (self.state == ACTIVE).any() and not len(joining):
            joining = waiting[np.argsort(self.join_step[waiting])[:1]]
        joining = self._join(joining)

        # Robots reported this step: those that acted (finished or not) and those that joined.
        reported = np.flatnonzero(active | np.isin(np.arange(m), joining))
        ids = self._ids(np.isin(np.arange(m), reported))
        obs = self._observe(reported)
        reward_of = dict(zip(ids, np.where(active, rewards, 0.0)[reported].tolist(), strict=True))
        terminated = dict(zip(ids, arrived[reported].tolist(), strict=True))
        # At the limit every robot reported is truncated, also one arriving at that very step
        # (terminated too): RLlib's ParallelPettingZooEnv ends an episode only when all are.
        truncated = dict.fromkeys(ids, over)
        if over:
            self.state[self.state == ACTIVE] = FINISHED
        self.agents = self._ids(self.state == ACTIVE)
        return obs, reward_of, terminated, truncated, self._infos(reported)

    # -- helpers -----------------------------------------------------------------------------

    def _ids(self, mask: np.ndarray) -> list[str]:
        return [self.possible_agents[i] for i in np.flatnonzero(mask)]

    def _index(self, agent_id: str) -> int:
        try:
            return self.possible_agents.index(agent_id)
        except ValueError:
            raise ValueError(
                f"actions: unknown agent id {agent_id!r}; allowed: {self.possible_agents}"
            ) from None

    def _join(self, robots: np.ndarray) -> np.ndarray:
        """Places `robots` on free, unoccupied cells with nearby goals; returns those placed."""
        placed = []
        for i in robots:  # a few robots per step at most: joining is not a hot path
            occupied = self.pos[self.state == ACTIVE]
            free = self.free_cells
            if len(occupied):
                taken = (free[:, None, :] == occupied[None, :, :]).all(-1).any(-1)
                free = free[~taken]
            if len(free) < 2:
                continue  # the robot waits for room
            start = free[self.rng.integers(len(free))]
            dist = np.abs(self.free_cells - start).sum(axis=1)
            goals = self.free_cells[(dist > 0) & (dist <= self.goal_range)]
            if not len(goals):
                goals = self.free_cells[dist > 0]
            self.pos[i], self.goal[i] = start, goals[self.rng.integers(len(goals))]
            self.state[i] = ACTIVE
            placed.append(i)
        return np.asarray(placed, np.int64)

    def _observe(self, robots: np.ndarray) -> dict[str, np.ndarray]:
        """`(V, V, 3)` uint8 windows of `robots`, all built at once."""
        r, v = self.radius, self.view
        robots = np.asarray(robots, np.int64)
        others = np.zeros_like(self._padded_walls)
        on_grid = np.flatnonzero(self.state == ACTIVE)
        others[self.pos[on_grid, 0] + r, self.pos[on_grid, 1] + r] = True
        offsets = np.arange(v)
        rows = self.pos[robots, 0, None] + offsets  # (K, V) padded-array rows
        cols = self.pos[robots, 1, None] + offsets
        window = np.zeros((len(robots), v, v, 3), np.uint8)
        window[..., 0] = self._padded_walls[rows[:, :, None], cols[:, None, :]]
        window[..., 1] = others[rows[:, :, None], cols[:, None, :]]
        window[:, r, r, 1] = 0  # a robot's own cell is not "another robot"
        toward = np.clip(self.goal[robots] - self.pos[robots], -r, r) + r
        window[np.arange(len(robots)), toward[:, 0], toward[:, 1], 2] = 1
        window *= 255
        return {self.possible_agents[i]: window[k] for k, i in enumerate(robots)}

    def _infos(self, robots: np.ndarray) -> dict[str, dict[str, Any]]:
        return {self.possible_agents[i]: {"position": self.pos[i].copy()} for i in robots}
