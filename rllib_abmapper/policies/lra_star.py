"""A classical, learning-free policy for the agents: Local Repair A* (LRA*), vectorized.

The paper's comparison class, and the line a learned policy has to clear. Every agent follows a
shortest path to its goal on the static map (the goal's distance field) and looks only at the
units in its view: when its next cell is held by a unit, or about to be entered by a dynamic
obstacle moving in a straight line, it re-plans locally, picking the free neighbour (or staying)
with the smallest remaining distance plus random agitation that grows while it stays blocked, so
that blocked agents eventually side-step instead of waiting forever (Silver 2005).

With `yield_to_priority` (default), agents that pick the same cell, or crossing diagonals, settle
it by a random priority drawn each step: the winner moves, the others stay. This is the one-step
reservation of prioritised LRA*, the strongest form of the baseline; without it, contenders all
fail and pay the collision penalty, as the environment's rules say.

`shield="pibt"` replaces that yielding with the PIBT shield (`policies.shielding`): each agent's
candidates in the order of its local re-plan's score (cells other agents hold included, so that
it can ask them to move away), slack priorities.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import yield_moves
from rllib_abmapper.policies import episode_generators
from rllib_abmapper.policies.shielding import check_shield, pibt_team

_BACKTRACK_COST = 0.5


class LRAStarPolicy:
    """Local Repair A* for all agents of a `GridWorld` at once.

    Args:
        agitation: width of the uniform noise added to distances in a local re-plan, per step
            the agent has been blocked (capped at `max_agitation`).
        max_agitation: cap of the noise width.
        yield_to_priority: settle contested cells by a random priority (module docstring);
            False is `shield="none"`.
        seed: seed of the policy's own random generator.
        blocked_steps: what grows the agitation: `"own"`, the steps this policy chose to stay
            (it drives the agents), or `"world"`, the steps each agent actually stood
            (`GridWorld.waiting`), for labelling the states another policy drives the agents into.
        shield: `"none"`, `"yield"` or `"pibt"` (`policies.shielding.SHIELDS`); when given it
            replaces `yield_to_priority`.

    Example:
        >>> world = GridWorld({"scenario": "tiny", "seed": 0})
        >>> _ = world.reset()
        >>> policy = LRAStarPolicy(seed=0)
        >>> while not world.episode_over:
        ...     _ = world.step(policy.act(world))
        >>> 0.0 <= world.metrics()["success_rate"] <= 1.0
        True
    """

    def __init__(
        self,
        agitation: float = 0.4,
        max_agitation: float = 2.5,
        yield_to_priority: bool = True,
        seed: int | None = None,
        blocked_steps: str = "own",
        shield: str | None = None,
    ):
        if blocked_steps not in ("own", "world"):
            raise ValueError(f"blocked_steps must be 'own' or 'world', got {blocked_steps!r}")
        self.blocked_steps = blocked_steps
        self.agitation = agitation
        self.max_agitation = max_agitation
        self.shield = check_shield("yield" if yield_to_priority else "none", "shield")
        if shield is not None:
            self.shield = check_shield(shield)
        self.rng = np.random.default_rng(seed)
        self._blocked: np.ndarray | None = None

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` int64 actions for the world's current state (the policy's own generator)."""
        n = world.num_agents
        if self._blocked is None or self._blocked.shape != (n,) or world.t == 0:
            self._blocked = np.zeros(n, dtype=np.int64)
        choice, self._blocked = self._choose(world, self.rng, self._blocked)
        return choice

    def episode_state(self, seed: int) -> _EpisodeState:
        """The episode's generator and stay counters (`evaluation.BatchPolicy`)."""
        return _EpisodeState(episode_generators(seed, 1)[0])

    def act_batch(self, worlds: Sequence[GridWorld], states: Sequence[_EpisodeState]) -> np.ndarray:
        """`(B, N)` actions, world `b` with the generator and counters of `states[b]`."""
        out = []
        for world, state in zip(worlds, states, strict=True):
            if state.blocked is None:
                state.blocked = np.zeros(world.num_agents, dtype=np.int64)
            choice, state.blocked = self._choose(world, state.rng, state.blocked)
            out.append(choice)
        return np.stack(out)

    def _choose(
        self, world: GridWorld, rng: np.random.Generator, blocked: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """`(N,)` actions and the updated `(N,)` stay counters (`blocked_steps="own"`)."""
        n = world.num_agents
        if self.blocked_steps == "world":
            blocked = world.waiting
        score = self.local_scores(world, rng, blocked)
        if self.shield == "pibt":
            choice = pibt_team(world, -score, rng.random(n))
        else:
            choice = np.where(world.active, np.argmin(score, axis=1), 0)
        if self.shield == "yield":
            choice = yield_moves(
                world.cells, choice, world.neighbours, rng.random(n), world.grid_map
            )
        return choice.astype(np.int64), self.count_stays(choice, blocked)

    def count_stays(self, choice: np.ndarray, blocked: np.ndarray) -> np.ndarray:
        """`(N,)` stay counters after the step's `(N,)` actions (`blocked_steps="own"`)."""
        if self.blocked_steps == "own":
            return np.where(choice != 0, 0, blocked + 1)
        return blocked

    def local_scores(
        self, world: GridWorld, rng: np.random.Generator, blocked: np.ndarray
    ) -> np.ndarray:
        """`(N, A)` float64 scores of the local re-plan, lower preferred, `inf` where refused.

        The hook other policies build on (`policies.guided_pibt`): one draw of `rng` per call.

        Args:
            world: the world, before its step.
            rng: the episode's generator (the agitation noise).
            blocked: `(N,)` steps each agent has been blocked (it widens the noise).
        """
        gm = world.grid_map
        pos = world.cells
        active = world.active

        occupied = np.zeros(gm.num_cells, dtype=bool)
        blocking = active | (world.config.finished_agents == "block")
        # The PIBT shield sees the active agents' cells itself: they stay candidates there.
        occupied[pos[blocking & ~active if self.shield == "pibt" else blocking]] = True
        obstacles, obstacles_before = world.obstacle_cells, world.previous_obstacle_cells
        occupied[obstacles] = True
        # Cells the obstacles will enter if they keep their last step's direction.
        rows, cols = gm.cell_rows[obstacles], gm.cell_cols[obstacles]
        prow = rows + (rows - gm.cell_rows[obstacles_before])
        pcol = cols + (cols - gm.cell_cols[obstacles_before])
        inside = (prow >= 0) & (prow < gm.height) & (pcol >= 0) & (pcol < gm.width)
        occupied[(prow * gm.width + pcol)[inside]] = True

        cand = world.neighbours[pos]  # (N, A); column 0 is staying
        valid = cand >= 0
        safe = np.where(valid, cand, pos[:, None])
        valid[:, 1:] &= ~occupied[safe[:, 1:]]
        dist = self.candidate_costs(world, safe)
        noise_width = np.minimum(self.agitation * blocked, self.max_agitation)
        score = dist + noise_width[:, None] * rng.random(cand.shape)
        score += _BACKTRACK_COST * (cand == world.previous_cells[:, None])
        # Staying is the fallback, never preferred to an equally good free move.
        score[:, 0] += 0.25
        score[~valid] = np.inf
        return score

    def candidate_costs(self, world: GridWorld, candidates: np.ndarray) -> np.ndarray:
        """`(N, A)` float64 cost of each candidate move: its cell's remaining route distance.

        Args:
            world: the world in its current state.
            candidates: `(N, A)` flat cells each action leads to (the agent's own cell where
                the move is blocked).

        Subclasses that plan further ahead (`policies.lookahead`) override this.
        """
        return world.route_distance(candidates).astype(np.float64)


@dataclass
class _EpisodeState:
    """LRA*'s state in one episode: its generator and the steps each agent chose to stay."""

    rng: np.random.Generator
    blocked: np.ndarray | None = None
