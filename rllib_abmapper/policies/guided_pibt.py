"""LRA* and a learned actor together inside the PIBT shield: who orders the moves, who goes first.

`LRAStarPolicy(shield="pibt")` gives each agent LRA*'s candidate order (its local re-plan's
scores) and slack priorities (`env.pibt_shield.slack_priority`). `GuidedPIBTPolicy` keeps that
shield and lets a trained module (`checkpoints.load_module`) change one part of it:

* `order` -- whose candidate order PIBT follows: `lra_star` (LRA*'s), `learned` (the actor's
  greedy action first, then by logit), `go_wait` (LRA*'s, but the agent waits first where the
  actor's stay probability is above `stay_above`: the actor decides *whether* to go, LRA*
  *where*), `confident` (the actor's where its top probability is above `confident_above`,
  LRA*'s elsewhere).
* `priority` -- who chooses first: `slack` (today's), `stuck` (slack, raised by `stuck_weight`
  per step beyond `stuck_after` that the agent's route distance has not improved: agents that
  made no progress rise), `value` (the lowest critic value first), `q_gap` (SCRIMP-style: the
  largest loss of waiting first, `Q(preferred) - Q(stay)` of the module's per-agent critic),
  `slack_q_gap` and `slack_confidence` (slack first, ties by the q gap or by the actor's top
  probability instead of at random).

With `order="lra_star"` and `priority` `slack` or `stuck` no module is needed; with the defaults
the actions are those of `LRAStarPolicy(shield="pibt")`, draw for draw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.distance_fields import UNREACHABLE
from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.pibt_shield import slack_priority
from rllib_abmapper.policies import episode_generators
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.policies.shielding import pibt_team

__all__ = [
    "ORDERS",
    "PRIORITIES",
    "GuidedPIBTPolicy",
    "obstacle_crowding",
    "stuck_priority",
]

#: Whose candidate order PIBT follows (module docstring).
ORDERS = ("lra_star", "learned", "go_wait", "confident")
#: Who chooses first (module docstring).
PRIORITIES = ("slack", "stuck", "value", "q_gap", "slack_q_gap", "slack_confidence")
_NEED_CRITIC = ("value", "q_gap", "slack_q_gap")


def stuck_priority(
    budget_left: np.ndarray,
    remaining: np.ndarray,
    stuck: np.ndarray,
    uniforms: np.ndarray,
    after: int,
    weight: float,
) -> np.ndarray:
    """`(N,)` slack priorities, raised for agents whose route has not improved for a while.

    Args:
        budget_left: `(N,)` steps each agent has left.
        remaining: `(N,)` moves left on each agent's route.
        stuck: `(N,)` steps since each agent's route distance last reached a new minimum.
        uniforms: `(N,)` draws in [0, 1) that break ties.
        after: steps without progress before the raise starts.
        weight: slack units gained per further step without progress.

    Returns:
        `(N,)` float64, `slack_priority + weight * max(stuck - after, 0)`.
    """
    raise_by = weight * np.maximum(np.asarray(stuck, dtype=np.float64) - after, 0.0)
    return slack_priority(budget_left, remaining, uniforms) + raise_by


def obstacle_crowding(grid_map: GridMap, obstacle_cells: np.ndarray, radius: int) -> np.ndarray:
    """`(H*W,)` number of dynamic obstacles within `radius` (Chebyshev) of each cell.

    A box sum over the occupancy grid by cumulative sums: O(H*W), no loop over obstacles.
    """
    h, w = grid_map.height, grid_map.width
    grid = np.zeros((h + 2 * radius + 1, w + 2 * radius + 1))
    np.add.at(
        grid,
        (
            grid_map.cell_rows[obstacle_cells] + radius + 1,
            grid_map.cell_cols[obstacle_cells] + radius + 1,
        ),
        1.0,
    )
    c = grid.cumsum(0).cumsum(1)
    k = 2 * radius + 1
    box = c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]  # (H, W)
    return box.reshape(-1)


def _rank01(values: np.ndarray) -> np.ndarray:
    """`(N,)` ranks of `values` scaled into [0, 1): a tie-break that keeps slack first."""
    ranks = np.empty(len(values))
    ranks[np.argsort(values, kind="stable")] = np.arange(len(values))
    return ranks / max(len(values), 1)


@dataclass
class _EpisodeState:
    """One episode's generators (LRA*'s, the tie noise's) and counters."""

    rngs: list[np.random.Generator]
    blocked: np.ndarray | None = None
    best: np.ndarray | None = None
    stuck: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class GuidedPIBTPolicy:
    """LRA* + PIBT with a learned candidate order or priority (module docstring).

    Args:
        checkpoint: a checkpoint, trial or experiment folder (`abmapper train`), needed unless
            `order="lra_star"` and `priority` is `slack` or `stuck`.
        order: one of `ORDERS`.
        priority: one of `PRIORITIES`.
        stuck_after: `stuck`: steps without progress before an agent rises (8 and 5 were
            the best of six settings on tuning maps, docs/results.md).
        stuck_weight: `stuck`: slack units per further step.
        stay_above: `go_wait`: the actor's stay probability above which an agent waits first.
        confident_above: `confident`: the actor's top probability above which its order is used.
        agitation: LRA*'s noise width per blocked step (`LRAStarPolicy`).
        max_agitation: its cap.
        crowd_weight: extra cost per dynamic obstacle within `crowd_radius` (Chebyshev) of a
            move's cell: among equally short ways, the one with fewer obstacles (0: off; it
            changes LRA*'s scores, so the `learned` order ignores it).
        crowd_radius: that square's half-width.
        tie_noise: width of uniform noise on LRA*'s scores at every step (its own agitation is
            0 until an agent is blocked, so equally short moves go in action order): below 0.25
            it only reorders equally short moves, spreading agents over equal routes (0: off).
        reroute_after: an agent whose every route-shortening move leads into an obstacle that
            has stood there for this many steps or more is scored by a distance field that
            treats those standing obstacles as walls (0: off): it goes around a stand-off.
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        order: str = "lra_star",
        priority: str = "slack",
        stuck_after: int = 8,
        stuck_weight: float = 5.0,
        stay_above: float = 0.5,
        confident_above: float = 0.9,
        agitation: float = 0.4,
        max_agitation: float = 2.5,
        crowd_weight: float = 0.0,
        crowd_radius: int = 2,
        tie_noise: float = 0.0,
        reroute_after: int = 0,
    ):
        for name, value, allowed in (("order", order, ORDERS), ("priority", priority, PRIORITIES)):
            if value not in allowed:
                raise ConfigError(
                    f"{name}: {value!r} is not allowed; allowed: {', '.join(allowed)}"
                )
        if stuck_after < 0 or stuck_weight < 0:
            raise ConfigError("stuck_after and stuck_weight: must be >= 0")
        for name, value in (("stay_above", stay_above), ("confident_above", confident_above)):
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name}: must be in [0, 1], got {value!r}")
        if crowd_weight < 0 or crowd_radius < 0:
            raise ConfigError("crowd_weight and crowd_radius: must be >= 0")
        self.crowd_weight, self.crowd_radius = crowd_weight, int(crowd_radius)
        if tie_noise < 0:
            raise ConfigError(f"tie_noise: must be >= 0, got {tie_noise!r}")
        self.tie_noise = tie_noise
        if reroute_after < 0:
            raise ConfigError(f"reroute_after: must be >= 0, got {reroute_after!r}")
        self.reroute_after = int(reroute_after)
        self.order, self.priority = order, priority
        self.stuck_after, self.stuck_weight = stuck_after, stuck_weight
        self.stay_above, self.confident_above = stay_above, confident_above
        self.lra = LRAStarPolicy(agitation, max_agitation, shield="pibt")
        self.needs_module = order != "lra_star" or priority not in ("slack", "stuck")
        self.module: Any = None
        if self.needs_module:
            if checkpoint is None:
                raise ConfigError(
                    f"checkpoint: order {order!r} with priority {priority!r} needs a checkpoint"
                )
            import torch

            from rllib_abmapper.checkpoints import load_module

            torch.set_num_threads(1)
            self.module, _ = load_module(checkpoint)
            if priority in _NEED_CRITIC and not hasattr(self.module, "q_values"):
                raise ConfigError(f"priority: {priority!r} needs a module with a critic")

    def episode_state(self, seed: int) -> _EpisodeState:
        """The episode's generators (the first is `LRAStarPolicy`'s) and counters."""
        return _EpisodeState(episode_generators(seed, 2))

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` actions (one episode's state kept across calls; reset at `t == 0`)."""
        if world.t == 0 or getattr(self, "_state", None) is None:
            self._state = self.episode_state(0)
        return self.act_batch([world], [self._state])[0]

    def act_batch(self, worlds: Sequence[GridWorld], states: Sequence[_EpisodeState]) -> np.ndarray:
        """`(B, N)` actions, world `b` with the generators and counters of `states[b]`."""
        learned = self._learned(worlds) if self.needs_module else None
        out = []
        for b, (world, state) in enumerate(zip(worlds, states, strict=True)):
            n = world.num_agents
            if state.blocked is None:
                state.blocked = np.zeros(n, dtype=np.int64)
            remaining = world.route_distance(world.cells)
            if state.best is None:
                state.best, state.stuck = remaining.copy(), np.zeros(n, dtype=np.int64)
            else:
                improved = remaining < state.best
                state.stuck = np.where(improved, 0, state.stuck + 1)
                state.best = np.minimum(state.best, remaining)
            rng = state.rngs[0]
            preferences = -self.lra.local_scores(world, rng, state.blocked)
            uniforms = rng.random(n)
            if self.tie_noise:
                # Its own generator: LRA*'s draws stay those of LRAStarPolicy.
                preferences = preferences - self.tie_noise * state.rngs[1].random(preferences.shape)
            if self.reroute_after:
                preferences = self._reroute(world, state, preferences)
            if self.crowd_weight:
                cand = world.neighbours[world.cells]
                crowd = obstacle_crowding(world.grid_map, world.obstacle_cells, self.crowd_radius)
                preferences = preferences - self.crowd_weight * crowd[np.maximum(cand, 0)]
            probs = q_gap = value = None
            if learned is not None:
                probs, q_gap, value = (None if x is None else x[b] for x in learned)
                preferences = self._order(preferences, probs)
            priority = self._priority(world, remaining, state.stuck, uniforms, probs, q_gap, value)
            choice = pibt_team(world, preferences, uniforms, priority)
            state.blocked = self.lra.count_stays(choice, state.blocked)
            out.append(choice)
        return np.stack(out)

    def _reroute(
        self, world: GridWorld, state: _EpisodeState, preferences: np.ndarray
    ) -> np.ndarray:
        """LRA*'s `(N, A)` preferences, agents in a stand-off scored around standing obstacles."""
        obstacles = world.obstacle_cells
        stood = state.extra.get("stood")
        same = obstacles == world.previous_obstacle_cells
        stood = np.where(same, stood + 1, 0) if stood is not None else np.zeros(len(obstacles), int)
        state.extra["stood"] = stood
        walls = np.zeros(world.grid_map.num_cells, dtype=bool)
        walls[obstacles[stood >= self.reroute_after]] = True
        if not walls.any():
            return preferences
        cells = world.cells
        cand = world.neighbours[cells]
        safe = np.where(cand >= 0, cand, cells[:, None])
        dist = world.route_distance(safe).astype(np.float64)
        shorter = (cand >= 0) & (dist < world.route_distance(cells)[:, None])
        stand_off = world.active & shorter.any(1) & ~(shorter & ~walls[safe]).any(1)
        if world.config.finished_agents == "block":
            walls[cells[~world.active]] = True
        out = preferences.copy()
        who = np.flatnonzero(stand_off)  # a few agents a step, not all
        if who.size == 0:
            return out
        # An obstacle standing on an agent's goal walls the others' routes, not the way to it.
        around = world.oracle.distances_without(world.goals[who], walls, open_goals=True)
        around = np.where(around < UNREACHABLE, around, np.inf)
        for k, i in enumerate(who):
            if not np.isfinite(around[k, cells[i]]):
                continue  # walled in for now: LRA*'s own scores, so that it can still be pushed
            out[i] -= np.where(cand[i] >= 0, around[k, safe[i]] - dist[i], 0.0)
        return out

    def _order(self, lra_pref: np.ndarray, probs: np.ndarray) -> np.ndarray:
        """`(N, A)` PIBT preferences from LRA*'s `(N, A)` and the actor's `(N, A)` probabilities."""
        if self.order == "lra_star":
            return lra_pref
        # The actor's order, its refusals (masked moves) kept, LRA*'s refusals too.
        learned = np.where(np.isfinite(lra_pref) & (probs > 0), probs, -np.inf)
        if self.order == "learned":
            return learned
        if self.order == "go_wait":
            out = lra_pref.copy()
            out[probs[:, 0] > self.stay_above, 0] = np.inf
            return out
        sure = probs.max(1) > self.confident_above
        return np.where(sure[:, None], learned, lra_pref)

    def _priority(
        self,
        world: GridWorld,
        remaining: np.ndarray,
        stuck: np.ndarray,
        uniforms: np.ndarray,
        probs: np.ndarray | None,
        q_gap: np.ndarray | None,
        value: np.ndarray | None,
    ) -> np.ndarray | None:
        """`(N,)` priorities of `self.priority`, or None for the shield's own slack ones."""
        left = world.budget - world.t
        if self.priority == "slack":
            return None
        if self.priority == "stuck":
            return stuck_priority(
                left, remaining, stuck, uniforms, self.stuck_after, self.stuck_weight
            )
        if self.priority == "value":
            return -value + 1e-9 * uniforms
        if self.priority == "q_gap":
            return q_gap + 1e-9 * uniforms
        tie = q_gap if self.priority == "slack_q_gap" else probs.max(1)
        return slack_priority(left, remaining, 0.999 * _rank01(tie + 1e-9 * uniforms))

    def _learned(
        self, worlds: Sequence[GridWorld]
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """`(B, N, A)` probabilities, `(B, N)` q gaps and `(B, N)` values (None if unused)."""
        import torch

        from rllib_abmapper.team_form import team_observation

        obs = [team_observation(w, *w.last_observation) for w in worlds]
        batch = {k: torch.from_numpy(np.stack([o[k] for o in obs])) for k in obs[0]}
        with torch.no_grad():
            logits = self.module.actor_logits(batch)
            probs = torch.softmax(logits.double(), -1)
            if self.priority not in _NEED_CRITIC:
                return probs.numpy(), None, None
            preferred = probs.argmax(-1)
            q = self.module.q_values(batch, preferred).double()
            value = (probs * q).sum(-1)
            gap = q.gather(-1, preferred[..., None])[..., 0] - q[..., 0]
        return probs.numpy(), gap.numpy(), value.numpy()
