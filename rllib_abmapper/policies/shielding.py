"""The shields a policy's actions can go through before the world executes them.

`none` executes the policy's actions as they are; `yield` lets agents whose moves conflict settle
it by a random priority, the losers staying (`env.move_conflicts.yield_moves`); `pibt` runs the
PIBT shield (`env.pibt_shield`) with the policy's action preferences, slack priorities, the
dynamic obstacles' cells blocked and the agents that an obstacle which stood is headed for asked
to give way. Numpy only: LRA*, a checkpoint and an exported actor share it.
"""

from __future__ import annotations

import numpy as np

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import yield_moves
from rllib_abmapper.env.pibt_shield import obstacle_pushes, pibt_actions, slack_priority

__all__ = ["SHIELDS", "check_shield", "pibt_team", "shield_team"]

#: The shields, in the order `--help` lists them.
SHIELDS = ("none", "yield", "pibt")


def check_shield(shield: object, field: str = "shield") -> str:
    """`shield` if it is one of `SHIELDS`; a `ConfigError` naming `field` otherwise."""
    if shield not in SHIELDS:
        raise ConfigError(f"{field}: {shield!r} is not a shield; allowed: {', '.join(SHIELDS)}")
    return str(shield)


def pibt_team(
    world: GridWorld,
    preferences: np.ndarray,
    uniforms: np.ndarray,
    priority: np.ndarray | None = None,
) -> np.ndarray:
    """`(N,)` actions of the PIBT shield for the world's current state.

    Args:
        world: the world, before its step.
        preferences: `(N, A)` scores per action, higher preferred (`pibt_actions`).
        uniforms: `(N,)` draws in [0, 1) that break ties between equal slacks.
        priority: optional `(N,)` distinct priorities, higher first, instead of the slack
            priorities (`uniforms` is then unused).
    """
    active, cells = world.active, world.cells
    blocked = np.zeros(world.grid_map.num_cells, dtype=bool)
    blocked[world.obstacle_cells] = True
    if world.config.finished_agents == "block":
        blocked[cells[~active]] = True
    if priority is None:
        priority = slack_priority(world.budget - world.t, world.route_distance(cells), uniforms)
    pushed = obstacle_pushes(cells, world.obstacle_cells, world.obstacle_trail, world.grid_map)
    return pibt_actions(
        cells, preferences, priority, world.neighbours, world.grid_map, blocked, active, pushed
    )


def shield_team(
    world: GridWorld,
    actions: np.ndarray,
    preferences: np.ndarray,
    shield: str,
    uniforms: np.ndarray,
) -> np.ndarray:
    """`(N,)` actions of a team after `shield`.

    Args:
        world: the world, before its step.
        actions: `(N,)` the policy's chosen actions.
        preferences: `(N, A)` its scores per action, higher preferred (logits, negated costs);
            for `pibt` the chosen action goes first, then the others by these scores.
        shield: one of `SHIELDS`.
        uniforms: `(N,)` draws in [0, 1): the yielding priorities, or PIBT's tie-breaks.
    """
    if shield == "none":
        return actions
    if shield == "yield":
        return yield_moves(
            world.cells, actions, world.neighbours, uniforms, world.grid_map, world.active
        )
    order = np.array(preferences, dtype=np.float64)
    order[np.arange(len(actions)), actions] = np.inf
    return pibt_team(world, order, uniforms)
