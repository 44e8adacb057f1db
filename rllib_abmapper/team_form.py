"""The team form: the one RLlib agent that holds every robot of an env step, and its keys.

What `TeamMAPFEnv`, `TeamWrapper`, the learner connectors, the RLModules, the callbacks and the
ONNX export agree on, in one place (as RLlib's `core/columns.py` is for RLlib's batch columns):

* the agent (and policy, and module) id `TEAM_ID`;
* the observation keys: `GRID` `(N, C, V, V)`, `VECTOR` `(N, D)`, `POSITIONS` `(N, 2)`,
  `ALIVE` `(N,)`, all float32;
* the keys of `infos[TEAM_ID]`: `AGENT_REWARDS` `(N,)` float32, `AGENT_DONES` `(N,)` bool,
  `AGENT_REACHED` `(N,)` bool (`TeamMAPFEnv`), `AGENT_ALIVE` `(N,)` bool (`TeamWrapper`),
  `EXPERT_ACTIONS` `(N,)` int64 (optional) and, on an episode's last step, `EPISODE_METRICS`;
* the parts of a team env both envs share: the spaces, the one-key action check, the team reward
  and the shape of what `reset` and `step` return.

numpy and gymnasium only: the env core, the ONNX export and an evaluation loop import it without
Ray or torch.

Example:
    >>> space = team_observation_space(2, 3, 5, np.zeros(4), np.ones(4))
    >>> space[GRID].shape, space[VECTOR].shape, space[ALIVE].shape
    ((2, 3, 5, 5), (2, 4), (2,))
    >>> team_reward(np.array([1.0, 3.0, 0.0]), np.array([True, True, False]), "mean")
    2.0
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from rllib_abmapper.env.grid_world import ACTIVE, GridWorld, check_actions

#: The single RLlib agent id of a team env, and the id of its policy and RLModule.
TEAM_ID = "team"

#: Observation keys (the `Dict` space of the team agent).
GRID = "grid"
VECTOR = "vector"
POSITIONS = "positions"
ALIVE = "alive"
#: In this order the ONNX export names its inputs.
OBSERVATION_KEYS = (GRID, VECTOR, POSITIONS, ALIVE)

#: Keys of `infos[TEAM_ID]`.
AGENT_REWARDS = "agent_rewards"
AGENT_DONES = "agent_dones"
AGENT_REACHED = "agent_reached"
AGENT_ALIVE = "agent_alive"
EXPERT_ACTIONS = "expert_actions"
EPISODE_METRICS = "episode_metrics"

#: How the scalar team reward folds the per-agent rewards.
TEAM_REWARDS = ("mean", "sum")

StepReturn = tuple[
    dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]
]


def team_observation(
    world: GridWorld, grid: np.ndarray, vector: np.ndarray
) -> dict[str, np.ndarray]:
    """The team form of a world's observations (the `TeamMAPFEnv` observation space).

    Args:
        world: the world the observations come from (positions and status).
        grid: `(N, C, V, V)` local views.
        vector: `(N, D)` per-agent vectors.

    Returns:
        `{GRID, VECTOR, POSITIONS: (N, 2), ALIVE: (N,)}`.
    """
    return {
        GRID: grid,
        VECTOR: vector,
        POSITIONS: world.positions.astype(np.float32),
        ALIVE: (world.status == ACTIVE).astype(np.float32),
    }


def team_observation_space(
    num_agents: int,
    channels: int,
    view: int,
    vector_low: np.ndarray,
    vector_high: np.ndarray,
    *,
    grid_bounds: tuple[float, float] = (0.0, 1.0),
    position_bounds: tuple[float, float] = (-np.inf, np.inf),
) -> gym.spaces.Dict:
    """The team agent's `Dict` observation space, all float32.

    Args:
        num_agents: rows `N`.
        channels: grid channels `C`.
        view: grid side `V`.
        vector_low: `(D,)` lower bounds of one agent's vector.
        vector_high: `(D,)` upper bounds of one agent's vector.
        grid_bounds: bounds of every grid cell.
        position_bounds: bounds of every (row, col) coordinate.

    Returns:
        `Dict(grid=(N, C, V, V), vector=(N, D), positions=(N, 2), alive=(N,))`.
    """
    n = num_agents
    return gym.spaces.Dict(
        {
            GRID: gym.spaces.Box(*grid_bounds, (n, channels, view, view), np.float32),
            VECTOR: gym.spaces.Box(
                np.tile(vector_low, (n, 1)).astype(np.float32),
                np.tile(vector_high, (n, 1)).astype(np.float32),
                dtype=np.float32,
            ),
            POSITIONS: gym.spaces.Box(*position_bounds, (n, 2), np.float32),
            ALIVE: gym.spaces.Box(0.0, 1.0, (n,), np.float32),
        }
    )


def become_team_env(
    env: Any, observation_space: gym.spaces.Dict, num_agents: int, num_actions: int
) -> None:
    """Gives a `MultiAgentEnv` the single agent `TEAM_ID` with a `MultiDiscrete([A] * N)` action.

    Sets `observation_spaces`, `action_spaces`, `possible_agents` and `agents`, the attributes
    RLlib 2.60's vector env and episodes read.
    """
    env.observation_spaces = {TEAM_ID: observation_space}
    env.action_spaces = {
        TEAM_ID: gym.spaces.MultiDiscrete(np.full(num_agents, num_actions, np.int64))
    }
    env.possible_agents = [TEAM_ID]
    env.agents = [TEAM_ID]


def team_actions(action_dict: Mapping[str, Any], num_agents: int, num_actions: int) -> np.ndarray:
    """The `(N,)` int64 team action of an action dict that must hold exactly `TEAM_ID`.

    Raises:
        ValueError: `TEAM_ID` is missing, another key is present, or the action has the wrong
            shape, type or range.
    """
    if set(action_dict) != {TEAM_ID}:
        raise ValueError(
            f"actions: expected exactly one key, the team agent {TEAM_ID!r}, holding "
            f"({num_agents},) ints in 0..{num_actions - 1}; got keys "
            f"{sorted(map(str, action_dict))}"
        )
    return check_actions(
        action_dict[TEAM_ID], (num_agents,), num_actions, f"actions[{TEAM_ID!r}] (team agent)"
    )


def team_reward(agent_rewards: np.ndarray, acted: np.ndarray, mode: str) -> float:
    """The scalar team reward: the sum of `agent_rewards`, or their mean over the agents that acted.

    The mean counts only agents that acted, so the team reward does not shrink as agents finish.

    Args:
        agent_rewards: `(N,)` rewards of the step.
        acted: the agents that acted in the step: an `(N,)` bool mask or their indices.
        mode: `"mean"` or `"sum"` (`TEAM_REWARDS`).
    """
    if mode == "sum":
        return float(agent_rewards.sum())
    acting = agent_rewards[acted]
    return float(acting.mean()) if acting.size else 0.0


def team_reset_return(
    obs: dict[str, np.ndarray], info: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """`({TEAM_ID: obs}, {TEAM_ID: info})`, what a team env's `reset` returns."""
    return {TEAM_ID: obs}, {TEAM_ID: info}


def team_step_return(
    obs: dict[str, np.ndarray],
    reward: float,
    terminated: bool,
    truncated: bool,
    info: dict[str, Any],
) -> StepReturn:
    """`(obs, rewards, terminateds, truncateds, infos)` keyed by `TEAM_ID`, plus `"__all__"`."""
    return (
        {TEAM_ID: obs},
        {TEAM_ID: reward},
        {TEAM_ID: terminated, "__all__": terminated},
        {TEAM_ID: truncated, "__all__": truncated},
        {TEAM_ID: info},
    )
