"""Validated configuration of the grid world, and the scenario presets it starts from.

RLlib hands environments a plain dict (`env_config`); `make_env_config` turns it into a frozen
`EnvConfig` once, on the driver and again in every EnvRunner, so a typo or a bad value fails with
the field named before any episode runs.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type, out of range, or impossible."""


#: The largest map side (rows or columns) of any map source: generated, ASCII, MovingAI or YAML.
#: Map files are checked against it before any array is allocated (a 100000 x 100000 header
#: would ask for 10 GB), and distance fields of larger maps would not fit in memory anyway.
MAX_MAP_SIDE = 1024

#: Steps of a lifelong episode (`tasks: lifelong`) when `horizon` is not set, one for every
#: scenario: one-shot episodes last at most 20-56 steps (the longest step budget, per scenario,
#: over 100 seeds), so 256 steps give each agent several goals.
DEFAULT_HORIZON = 256


class RewardConfig(BaseModel):
    """Per-agent, per-step reward terms (the paper's values by default).

    A unit's reward in one step is the action cost (`move` or `stay`), plus the collision penalty of
    a failed move, minus `off_route_lambda` times the distance from the new cell to the nearest cell
    of the guidance path shown at the previous step, plus `oscillation` when the agent moves back to
    the cell it held two steps ago, plus `goal` on arrival, plus `progress` times the shortest-path
    distance to the goal gained in the step (not in the paper; 0 by default: a potential-based
    shaping term that pays for getting closer and charges for backing off); all multiplied by
    `scale`.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    move: float = -0.01
    stay: float = -0.02
    static_collision: float = -5.0
    dynamic_collision: float = -0.25
    agent_collision: float = -0.25
    goal: float = 30.0
    oscillation: float = -0.3
    off_route_lambda: float = Field(0.3, ge=0.0)
    progress: float = Field(0.0, ge=0.0)
    scale: float = Field(1.0, gt=0.0)


class EnvConfig(BaseModel):
    """Everything that defines a world and its episodes. See the README's environment section.

    Map source, in order of precedence: `map_file` (reference YAML, MovingAI `.map`, ASCII `.txt`),
    `map_ascii` (inline ASCII art), else the seeded `map_generator`.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str = "crowded_1"
    num_agents: int = Field(35, ge=1)
    # Map.
    map_file: str | None = None
    map_ascii: str | None = None
    map_generator: Literal["warehouse", "random", "empty", "maze", "rooms"] = "warehouse"
    map_height: int = Field(25, ge=2, le=MAX_MAP_SIDE)
    map_width: int = Field(31, ge=2, le=MAX_MAP_SIDE)
    obstacle_density: float = Field(0.27, ge=0.0, lt=0.6)
    # Family parameters (env/map_generator.py; maze and rooms ignore obstacle_density): the share
    # of a maze's closed walls opened to make loops, and the rooms' side and doors per wall.
    maze_loop_fraction: float = Field(0.1, ge=0.0, le=1.0)
    room_size: int = Field(7, ge=2, le=MAX_MAP_SIDE)
    doors_per_wall: int = Field(1, ge=1, le=MAX_MAP_SIDE)
    map_seed: int = 0
    # Dynamic obstacles.
    num_dynamic_obstacles: int = Field(30, ge=0)
    blind_obstacle_fraction: float = Field(0.6, ge=0.0, le=1.0)
    obstacle_patience: int = Field(5, ge=0)
    obstacle_agitation: float = Field(0.5, ge=0.0)
    # Moves and observations.
    connectivity: Literal[4, 8] = 8
    # "cut": a diagonal move may pass the corner of a static obstacle, the paper's rule; "forbid":
    # it needs both cells beside it free of static obstacles (MovingAI), for agents and obstacles.
    diagonal_corners: Literal["cut", "forbid"] = "cut"
    # "fail": all agents that contest a cell (or cross diagonally) fail, the paper's rule;
    # "yield": a random priority lets one go, the others stay (not in the paper);
    # "pibt": a PIBT shield executes the proposed moves (env/pibt_shield.py; not in the paper).
    agent_conflicts: Literal["fail", "yield", "pibt"] = "fail"
    obs_radius: int = Field(7, ge=3, le=15)  # the sub-goal, 3 cells ahead, must be in view
    observation: Literal["default", "reference"] = "default"
    trail_length: int = Field(3, ge=0, le=8)
    guidance_length: int = Field(7, ge=3, le=30)
    # Append the steps an agent has stood still to its observation vector (not in the paper).
    observe_waiting: bool = False
    # Add a channel of where the dynamic obstacles are forecast to be over the next steps
    # (env/obstacle_forecast.py; not in the paper): 0 = off, else the steps ahead (default
    # observation only). `forecast_model`: `fit` (the shipped table fit on roll-outs) or `heading`.
    forecast_steps: int = Field(0, ge=0, le=8)
    forecast_model: Literal["fit", "heading"] = "fit"
    # Tasks and episodes.
    start_placement: Literal["near_goal", "centre"] = "near_goal"
    goal_range: int = Field(6, ge=1)
    centre_fraction: float = Field(0.5, gt=0.0, le=1.0)
    budget_factor: float = Field(4.0, gt=0.0)
    done_fraction: float = Field(0.99, gt=0.0, le=1.0)
    finished_agents: Literal["block", "vanish"] = "block"
    # "static": guidance paths and distances on the static map; "around_finished": re-planned
    # around finished agents that block (env/agent_routes.py).
    route_planning: Literal["static", "around_finished"] = "static"
    # "one_shot": one goal per agent, the paper's episodes; "lifelong": an agent on its goal
    # gets the next one of its seeded goal sequence at once and the episode runs `horizon`
    # steps (env/goal_sequences.py; not in the paper, POGEMA's lifelong track).
    tasks: Literal["one_shot", "lifelong"] = "one_shot"
    # Steps of a lifelong episode; unset: DEFAULT_HORIZON. Declared after `tasks`, which the
    # check below reads.
    horizon: int | None = Field(None, ge=1)
    rewards: RewardConfig = RewardConfig()
    # Used by the learned models, stored with the scenario it was tuned for.
    z_neighbours: int = Field(3, ge=1)
    # RLlib front-ends.
    team_reward: Literal["mean", "sum"] = "mean"
    # TeamMAPFEnv adds LRA*'s action for each robot's observation to its infos, the labels of
    # ABMapper's `imitation_coeff` term (not in the paper; PRIMAL-style imitation).
    expert_actions: bool = False
    flatten_observations: bool = False
    seed: int | None = None
    # Settings drawn per episode by the team front-end (env/episode_sampling.py; not in the
    # paper): field -> list of values or {range: [low, high]}. The world itself ignores it.
    episode_sampling: dict[str, Any] | None = None

    @field_validator("horizon")
    @classmethod
    def _horizon_needs_lifelong(cls, value: int | None, info: ValidationInfo) -> int | None:
        if value is not None and info.data.get("tasks") == "one_shot":
            # A setting the episodes would ignore is refused, not silently dropped.
            raise ValueError(
                "only lifelong episodes have a horizon; set tasks: lifelong, or leave horizon "
                "unset with tasks: one_shot (their length comes from budget_factor)"
            )
        return value

    @model_validator(mode="after")
    def _one_map_source(self) -> EnvConfig:
        if self.map_file is not None and self.map_ascii is not None:
            raise ValueError("give at most one of map_file and map_ascii")
        if self.forecast_steps and self.observation != "default":
            raise ValueError(
                "forecast_steps needs observation: default (the reference layout has no forecast "
                "channel); set forecast_steps: 0 or observation: default"
            )
        return self


#: The paper's four environments (SPEC section 2) plus a tiny one for tests and debugging.
SCENARIOS: dict[str, dict[str, Any]] = {
    "crowded_1": {
        "num_agents": 35,
        "map_generator": "warehouse",
        "map_height": 25,
        "map_width": 31,
        "obstacle_density": 0.27,
        "z_neighbours": 3,
    },
    "crowded_2": {
        "num_agents": 35,
        "map_generator": "random",
        "map_height": 20,
        "map_width": 20,
        "obstacle_density": 0.0075,
        "start_placement": "centre",
        "z_neighbours": 5,
    },
    "crowded_3": {
        "num_agents": 175,
        "map_generator": "warehouse",
        "map_height": 60,
        "map_width": 65,
        "obstacle_density": 0.26,
        "z_neighbours": 15,
    },
    "non_crowded": {
        "num_agents": 70,
        "map_generator": "warehouse",
        "map_height": 60,
        "map_width": 65,
        "obstacle_density": 0.26,
        "z_neighbours": 6,
    },
    "tiny": {
        "num_agents": 4,
        "map_generator": "warehouse",
        "map_height": 9,
        "map_width": 9,
        "obstacle_density": 0.1,
        "num_dynamic_obstacles": 2,
        "goal_range": 3,
        "z_neighbours": 2,
    },
}

_FIELDS = tuple(EnvConfig.model_fields)


def _format_errors(err: ValidationError, prefix: str, raw: Mapping[str, Any]) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(config)"
        if e["type"] == "extra_forbidden":
            parent = RewardConfig.model_fields if loc.startswith("rewards.") else _FIELDS
            name = loc.rsplit(".", 1)[-1]
            close = difflib.get_close_matches(name, list(parent), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            lines.append(
                f"{prefix}.{loc}: unknown key{hint} Allowed keys: {', '.join(sorted(parent))}"
            )
        else:
            got = e.get("input")
            lines.append(f"{prefix}.{loc}: {e['msg']} (got {got!r})")
    # One line, as every other refusal of the CLI: `abmapper: invalid environment config: ...`.
    return "invalid environment config: " + "; ".join(lines)


def make_env_config(raw: Mapping[str, Any] | EnvConfig | None = None) -> EnvConfig:
    """Merges `raw` over its scenario preset and validates the result.

    Args:
        raw: an `env_config` dict (RLlib's `EnvContext` is one), an `EnvConfig`, or None for the
            default scenario. Its optional `scenario` key names the preset to start from
            (default `crowded_1`); every other key overrides the preset.

    Returns:
        The frozen, validated config.

    Raises:
        ConfigError: naming each bad field, with the allowed keys or values.
    """
    if isinstance(raw, EnvConfig):
        return raw
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"env_config: expected a mapping of settings, got {raw!r}")
    raw = dict(raw)
    bad_keys = [k for k in raw if not isinstance(k, str)]
    if bad_keys:
        raise ConfigError(f"env_config: keys must be names (strings), got {bad_keys[0]!r}")
    scenario = raw.get("scenario", "crowded_1")
    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise ConfigError(
            f"env_config.scenario: unknown scenario {scenario!r}; allowed: {', '.join(SCENARIOS)}"
        )
    merged = {**SCENARIOS[scenario], **raw, "scenario": scenario}
    try:
        return EnvConfig.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format_errors(err, "env_config", raw)) from None
