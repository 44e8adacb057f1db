"""Small helpers shared by the grid-world rule tests: scripted worlds and actions by name."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld, StepResult

# Action indices (rllib_abmapper.env.grid_map): the 4-connected set is the first five.
STAY, UP, RIGHT, DOWN, LEFT, UP_RIGHT, DOWN_RIGHT, DOWN_LEFT, UP_LEFT = range(9)

#: Reward overrides that leave only the action cost and the event terms.
NO_ROUTE = {"off_route_lambda": 0.0}

Cells = Sequence[Sequence[int]]


def open_map(height: int, width: int) -> str:
    """ASCII art of an obstacle-free map."""
    return "\n".join("." * width for _ in range(height))


def make_world(
    map_ascii: str, num_agents: int, num_obstacles: int = 0, **overrides: Any
) -> GridWorld:
    """A reset world on an ASCII map with a fixed seed; `overrides` are more env_config keys."""
    config = {
        "map_ascii": map_ascii,
        "num_agents": num_agents,
        "num_dynamic_obstacles": num_obstacles,
        "seed": 0,
        **overrides,
    }
    world = GridWorld(config)
    world.reset()
    return world


def scripted(
    map_ascii: str,
    starts: Cells,
    goals: Cells,
    obstacles: Cells = (),
    obstacle_goals: Cells | None = None,
    **overrides: Any,
) -> GridWorld:
    """A world reset to the given starts/goals and dynamic obstacles (row, col cells)."""
    world = make_world(map_ascii, len(starts), len(obstacles), **overrides)
    options: dict[str, Any] = {"starts": starts, "goals": goals}
    if obstacles:
        options["obstacle_positions"] = obstacles
        if obstacle_goals is not None:
            options["obstacle_goals"] = obstacle_goals
    world.reset(options=options)
    return world


def act(world: GridWorld, *actions: int) -> StepResult:
    """Steps the world with one action per agent."""
    return world.step(np.asarray(actions, dtype=np.int64))


def pos(world: GridWorld, agent: int) -> tuple[int, int]:
    """(row, col) of one agent."""
    r, c = world.positions[agent]
    return int(r), int(c)


def obstacle_pos(world: GridWorld, k: int = 0) -> tuple[int, int]:
    """(row, col) of one dynamic obstacle."""
    r, c = world.obstacle_positions[k]
    return int(r), int(c)


def rc(world: GridWorld, flat: int) -> tuple[int, int]:
    """Flat cell index -> (row, col)."""
    r, c = divmod(int(flat), world.grid_map.width)
    return r, c


def collisions(world: GridWorld) -> tuple[float, float, float]:
    """(static, dynamic, agent) collision counts of the episode so far."""
    m = world.metrics()
    return m["static_collisions"], m["dynamic_collisions"], m["agent_collisions"]
