"""One episode of a policy, kept for hindsight planning: the obstacles' cells at every step.

`record_episode` plays an episode (LRA* with yielding, as `abmapper evaluate --policy lra_star`,
in `abmapper bound`) and keeps each agent's start, goal, shortest-path length and step budget and
the dynamic obstacles' cells after every step. When the episode ends before the largest budget
(every agent finished, or more than `done_fraction` arrived), the obstacles walk on with the
world's own obstacle step, the agents standing where they finished, up to that budget: a plan
made in hindsight may use every agent's whole budget.

The obstacles react to the agents (they go around units, blind ones wait behind agents), so
their recorded walk belongs to this policy's episode: planned agents that would have stood
elsewhere would have met other obstacle moves. Plans against the record are estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rllib_abmapper.env.agent_status import ACTIVE
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import Policy, run_episode


@dataclass(frozen=True)
class EpisodeRecord:
    """An episode's tasks and its recorded dynamic obstacles.

    Attributes:
        seed: the world seed of the episode.
        starts: `(N,)` flat start cells.
        goals: `(N,)` flat goal cells.
        distances: `(N,)` shortest-path lengths from start to goal on the static map.
        budgets: `(N,)` step budgets: agent `i` must arrive at a step `t <= budgets[i]`.
        obstacle_cells: `(T + 1, M)` flat cells of the dynamic obstacles at each time, row 0 at
            the reset, `T = budgets.max()`.
        agent_cells: `(T + 1, N)` the policy's agents at each time (standing still after the
            episode's end).
        arrival: `(N,)` the step each agent of the policy arrived (-1 where it did not).
        episode_length: steps the policy's episode ran; later rows are the obstacles' walk on.
        finished_block: finished agents stay on the grid (`finished_agents: block`).
        metrics: the policy's `GridWorld.metrics()` of the episode.
    """

    seed: int
    starts: np.ndarray
    goals: np.ndarray
    distances: np.ndarray
    budgets: np.ndarray
    obstacle_cells: np.ndarray
    agent_cells: np.ndarray
    arrival: np.ndarray
    episode_length: int
    finished_block: bool
    metrics: dict[str, float]

    @property
    def horizon(self) -> int:
        """`T`, the last time step of the record."""
        return self.obstacle_cells.shape[0] - 1


def record_episode(world: GridWorld, policy: Policy, seed: int) -> EpisodeRecord:
    """Plays episode `seed` with `policy` in `world` and records it (module docstring).

    The episode, and so the policy's metrics, are those of `run_episode(world, policy, seed)` and
    of `evaluate`'s episode with that world seed.
    """
    frames: list[np.ndarray] = []
    agents: list[np.ndarray] = []

    def on_step(w: GridWorld) -> None:
        agents.append(w.cells.copy())
        frames.append(w.obstacle_cells.copy())

    metrics, _ = run_episode(world, policy, seed, on_step=on_step)
    length = world.t
    horizon = int(world.budget.max())
    block = world.config.finished_agents == "block"
    if length < horizon:
        held = np.zeros(world.grid_map.num_cells, dtype=bool)
        standing = np.ones(world.num_agents, dtype=bool) if block else world.status == ACTIVE
        held[world.cells[standing]] = True
        for _ in range(horizon - length):
            world.obstacles.step(world.rng, held)
            frames.append(world.obstacles.pos.copy())
            agents.append(agents[-1])
    return EpisodeRecord(
        seed=seed,
        starts=agents[0],
        goals=world.goals.copy(),
        distances=world.initial_distance.copy(),
        budgets=world.budget.copy(),
        obstacle_cells=np.stack(frames[: horizon + 1]).astype(np.int64),
        agent_cells=np.stack(agents[: horizon + 1]).astype(np.int64),
        arrival=world.arrival.copy(),
        episode_length=length,
        finished_block=block,
        metrics=metrics,
    )
