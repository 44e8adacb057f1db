"""The multi-agent grid world: agents, goals, dynamic obstacles, the step rules and the metrics.

Pure numpy: no Ray, no torch. The RLlib front-ends in `rllib_abmapper.multi_agent_envs` wrap it.

Step rules (SPEC section 2). Dynamic obstacles move first, then all agents at once. An agent's move
fails, and the agent stays where it is, when the target cell
  * is off the map or a static obstacle, or, with `diagonal_corners: forbid`, the move is a
    diagonal past a static obstacle's corner (static collision),
  * was held by a dynamic obstacle at the previous step or is entered by one now, or the move
    crosses an obstacle's diagonal move (dynamic collision),
  * was held by an agent at the previous step, is targeted by another agent, or the move crosses
    another agent's diagonal move (agent collision; both agents of a conflict fail).
Because no unit may enter a cell held at the previous step, swaps are impossible and failures do
not cascade. An agent on its goal is finished: it stays there as an obstacle (or vanishes with
`finished_agents="vanish"`), its actions are ignored and its rewards are 0. An agent that has used
its step budget (`budget_factor` x its initial shortest-path length) without arriving is finished
too (timed out). The episode runs until every agent is finished or more than `done_fraction` of
them reached their goals; it never ends on a collision.

With `tasks="lifelong"` (not in the paper; POGEMA's lifelong track) an agent that reaches its goal
is rewarded and gets the next goal of its seeded sequence in the same step (`goal_sequences.py`):
no agent ever finishes or times out, and the episode is truncated after `horizon` steps.

With `agent_conflicts="yield"` (not in the paper), agents whose moves would conflict with each
other (same target cell, crossing diagonals) settle it before the move by a random priority drawn
each step: the winner moves on, the others stay (and are rewarded as staying, without a collision).
This is the one-step reservation a prioritised execution layer gives real robots; moves into
cells units hold stay failures.

With `agent_conflicts="pibt"` (not in the paper) the policy proposes and a PIBT shield
(`env/pibt_shield.py`) executes: each agent takes its proposed action if it is free, else its
other moves ordered by route distance (staying before a move that gains nothing), in the order
of slack priorities (budget left minus route distance, ties drawn each step), and an agent that
wants a lower-priority agent's cell makes it move away. The shield sees what is known before the
move (every agent's cell, the obstacles' cells), so agents never collide with each other nor
enter a cell a unit holds; a move into a cell an obstacle enters in this step still fails.
Rewards are those of the executed action.

Longer than 500 lines on purpose: `step` reads as the rule list above, with the read-only views
the policies use beside it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from rllib_abmapper.env.agent_routes import AgentRoutes
from rllib_abmapper.env.agent_status import ACTIVE, REACHED, TIMED_OUT
from rllib_abmapper.env.config import DEFAULT_HORIZON, ConfigError, EnvConfig, make_env_config
from rllib_abmapper.env.distance_fields import shared_oracle
from rllib_abmapper.env.dynamic_obstacles import DynamicObstacles
from rllib_abmapper.env.goal_sequences import GOAL_STREAM, GoalSequences
from rllib_abmapper.env.grid_map import GridMap, action_deltas
from rllib_abmapper.env.map_formats import MapFormatError, load_map, parse_ascii
from rllib_abmapper.env.map_generator import generate_map
from rllib_abmapper.env.move_conflicts import contested, crossed, move_keys, yield_moves
from rllib_abmapper.env.observations import ObservationBuilder
from rllib_abmapper.env.obstacle_forecast import MotionModel, ObstacleForecast
from rllib_abmapper.env.pibt_shield import pibt_actions, slack_priority
from rllib_abmapper.env.task_sampling import check_fixed_tasks, sample_centre, sample_near_goal


def _read_only(array: np.ndarray) -> np.ndarray:
    """A view of `array` that cannot be written through."""
    view = array.view()
    view.flags.writeable = False
    return view


class StepResult(NamedTuple):
    """What one `GridWorld.step` returns.

    Attributes:
        grid: `(N, C, V, V)` float32 observation windows.
        vector: `(N, D)` float32 observation vectors.
        rewards: `(N,)` float32 rewards of this step (0 for agents finished before it).
        reached: `(N,)` bool, agents that reached their goal in this step.
        timed_out: `(N,)` bool, agents whose budget ran out in this step.
        terminated: the episode ended because more than `done_fraction` of the agents arrived.
        truncated: the episode ended because every other agent's budget ran out (lifelong
            tasks: the episode reached its horizon).
    """

    grid: np.ndarray
    vector: np.ndarray
    rewards: np.ndarray
    reached: np.ndarray
    timed_out: np.ndarray
    terminated: bool
    truncated: bool


def check_actions(
    value: Any, shape: tuple[int, ...], num_actions: int, name: str, note: str = ""
) -> np.ndarray:
    """Integer actions of a given shape in `[0, num_actions)` as int64, or a ValueError naming `name`.

    Integral floats (some clients send 3.0) are accepted. The RLlib front-ends call this with
    the RLlib agent's name (`actions['team']`, `actions['agent_3']`, shape `()`).
    """
    arr = np.asarray(value)
    if arr.shape != shape:
        what = "one integer action" if shape == () else f"shape {shape}, one action per agent"
        raise ValueError(f"{name}: expected {what}, got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind != "f" or (arr != np.round(arr)).any():
            raise ValueError(
                f"{name}: expected integers in 0..{num_actions - 1}, got dtype {arr.dtype}"
            )
        arr = arr.astype(np.int64)
    # Read as unsigned (same size and byte order), a negative action is huge: one reduction
    # tests both bounds.
    if arr.size and arr.view(arr.dtype.str.replace("i", "u")).max() >= num_actions:
        bad = arr[(arr < 0) | (arr >= num_actions)].flat[0]
        raise ValueError(f"{name}: {bad} is out of range; allowed 0..{num_actions - 1}{note}")
    return arr


def build_map(config: EnvConfig) -> tuple[GridMap, np.ndarray | None, np.ndarray | None]:
    """The static map of a config and the fixed `(N, 2)` starts/goals it may carry."""
    if config.map_file is not None:
        spec = load_map(config.map_file)
    elif config.map_ascii is not None:
        spec = parse_ascii(config.map_ascii, source="map_ascii")
    else:
        try:
            grid = generate_map(
                config.map_generator,
                config.map_height,
                config.map_width,
                config.obstacle_density,
                config.map_seed,
                loop_fraction=config.maze_loop_fraction,
                room_size=config.room_size,
                doors_per_wall=config.doors_per_wall,
            )
        except ValueError as err:
            raise ConfigError(f"env_config: {err}") from None
        return grid, None, None
    return spec.grid_map, spec.starts, spec.goals


class GridWorld:
    """A dynamic, crowded multi-agent path-finding world, stepped for all agents at once.

    Args:
        config: an `env_config` dict (merged over its `scenario` preset) or an `EnvConfig`.
        check_tasks: draw one set of tasks now, so that a setting whose tasks cannot be drawn
            fails here rather than at the first reset. An owner that has already built a world
            of the same config with the check (`EpisodeSampler`) turns it off: the check is
            deterministic, and half of what a world on a known map costs to build.

    Example:
        >>> world = GridWorld({"scenario": "tiny", "seed": 0})
        >>> grid, vector = world.reset()
        >>> grid.shape, vector.shape
        ((4, 5, 15, 15), (4, 5))
        >>> out = world.step(np.zeros(world.num_agents, dtype=np.int64))
        >>> out.rewards.shape
        (4,)
    """

    def __init__(
        self, config: Mapping[str, Any] | EnvConfig | None = None, *, check_tasks: bool = True
    ):
        self.config = cfg = make_env_config(config)
        try:
            self.grid_map, fixed_starts, fixed_goals = build_map(cfg)
        except MapFormatError as err:
            field = "map_file" if cfg.map_file is not None else "map_ascii"
            raise ConfigError(f"env_config.{field}: {err}") from None
        gm = self.grid_map
        self.num_agents = n = cfg.num_agents
        self.deltas = action_deltas(cfg.connectivity)
        self.num_actions = len(self.deltas)
        self._neighbours = gm.neighbours(cfg.connectivity, cfg.diagonal_corners)
        self._components = gm.components(cfg.connectivity, cfg.diagonal_corners)
        self._fixed: tuple[np.ndarray, np.ndarray] | None = None
        if fixed_starts is not None and fixed_goals is not None:
            if len(fixed_starts) != n:
                raise ConfigError(
                    f"env_config.num_agents: the map file defines {len(fixed_starts)} agents, "
                    f"num_agents is {n}; set num_agents to {len(fixed_starts)}"
                )
            self._fixed = (self._flat(fixed_starts), self._flat(fixed_goals))
            try:
                check_fixed_tasks(gm, self._components, *self._fixed, n)
            except ConfigError as err:  # name the file that fixes the tasks
                field = "map_file" if cfg.map_file is not None else "map_ascii"
                raise ConfigError(f"env_config.{field}: map {gm.name!r}: {err}") from None
        free = gm.free_cells.size
        if free == 0:
            source = (
                "map_file"
                if cfg.map_file is not None
                else "map_ascii"
                if cfg.map_ascii is not None
                else "obstacle_density"
            )
            raise ConfigError(
                f"env_config.{source}: map {gm.name!r} ({gm.height} x {gm.width}) has no free "
                f"cell; the {n} agents need at least {n} free cells"
            )
        if n + cfg.num_dynamic_obstacles > free:
            room = free - cfg.num_dynamic_obstacles
            if room >= 1:
                field, allowed = "num_agents", f"num_agents <= {room}"
            elif free > n:
                field, allowed = "num_dynamic_obstacles", f"num_dynamic_obstacles <= {free - n}"
            else:  # the agents alone do not fit
                field, allowed = "num_agents", f"num_agents + num_dynamic_obstacles <= {free}"
            raise ConfigError(
                f"env_config.{field}: {n} agents and {cfg.num_dynamic_obstacles} dynamic "
                f"obstacles need {n + cfg.num_dynamic_obstacles} cells but map {gm.name!r} has "
                f"{free} free cells; allowed: {allowed}"
            )
        self.oracle = shared_oracle(gm, cfg.connectivity, cfg.diagonal_corners)
        self.lifelong = cfg.tasks == "lifelong"
        #: Steps of a lifelong episode (None for one-shot tasks).
        self.horizon = (cfg.horizon or DEFAULT_HORIZON) if self.lifelong else None
        self._goal_sequences = GoalSequences(gm, self._components) if self.lifelong else None
        # Goal entropy of episodes reset without a seed: a stream of its own, so drawing it
        # leaves the world's generator (obstacles, yielding) as in one-shot episodes.
        self._goal_seeds = np.random.default_rng(
            None if cfg.seed is None else [cfg.seed, GOAL_STREAM]
        )
        # Around finished agents only where they stay on the grid (lifelong agents never finish).
        planning = (
            cfg.route_planning if cfg.finished_agents == "block" and not self.lifelong else "static"
        )
        self.routes = AgentRoutes(self.oracle, planning)
        self.obstacles = DynamicObstacles(
            gm,
            self.oracle,
            cfg.num_dynamic_obstacles,
            cfg.blind_obstacle_fraction,
            cfg.obstacle_patience,
            cfg.obstacle_agitation,
            # The obstacles' backtrack cost needs their last cell even without drawn trails.
            max(cfg.trail_length, 1),
        )
        self.observer = ObservationBuilder(
            gm,
            cfg.obs_radius,
            cfg.observation,
            cfg.trail_length,
            cfg.observe_waiting,
            forecast_channel=cfg.forecast_steps > 0,
        )
        self.forecast = None
        if cfg.forecast_steps:
            model = MotionModel.named(cfg.forecast_model, cfg.connectivity)
            self.forecast = ObstacleForecast(gm, self._neighbours, model, cfg.forecast_steps)
        self.rng = np.random.default_rng(cfg.seed)
        self._idx = np.arange(n)
        # Constants the step reads every step, looked up once (at 35 agents the step is mostly
        # per-call overhead, so a property call or a rebuilt table shows in its cost).
        self._num_cells = gm.num_cells
        self._block = cfg.finished_agents == "block"
        self._move_keys = gm.derived(
            ("move_keys", cfg.connectivity, cfg.diagonal_corners),
            lambda: move_keys(self._neighbours, gm),
        )
        self._spare = gm.num_cells + self._idx  # cells no agent can target: vertex test keys
        self.episode_over = True  # no episode until reset()
        #: Whether finished agents' observation rows are built. False (set by an evaluation
        #: whose policy never reads them) leaves them zeros; active agents' rows are the same.
        self.observe_finished = True
        # Fail now, not in the first reset on a remote worker, if tasks cannot be drawn.
        if self._fixed is None and check_tasks:
            self._sample_tasks(np.random.default_rng(0))

    # ----------------------------------------------------------------------------------------
    # Episode life cycle

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Starts an episode; returns the `(grid, vector)` observations.

        Args:
            seed: re-seeds the world's generator (same seed, same episode).
            options: scripted episodes: `starts`, `goals` (`(N, 2)` rows/cols),
                `obstacle_positions`, `obstacle_goals` (`(M, 2)`).
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        options = dict(options or {})
        unknown = set(options) - {"starts", "goals", "obstacle_positions", "obstacle_goals"}
        if unknown:
            raise ConfigError(
                f"reset options: unknown keys {sorted(unknown)}; allowed: starts, goals, "
                "obstacle_positions, obstacle_goals"
            )
        gm, n = self.grid_map, self.num_agents
        if "starts" in options or "goals" in options:
            starts = self._flat(options["starts"])
            goals = self._flat(options["goals"])
            check_fixed_tasks(gm, self._components, starts, goals, n)
        elif self._fixed is not None:
            starts, goals = (a.copy() for a in self._fixed)
        else:
            starts, goals = self._sample_tasks(self.rng)
        self.goals = goals
        self.routes.reset(goals)
        self.initial_distance = self.routes.distance(starts).astype(np.int64)
        self.budget = np.maximum(
            1, np.ceil(self.config.budget_factor * self.initial_distance)
        ).astype(np.int64)
        self.max_steps = self.horizon if self.lifelong else int(self.budget.max())
        self.goal_start = np.zeros(n, dtype=np.int64)  # step the current goal was given
        self.goals_reached = np.zeros(n, dtype=np.int64)
        if self._goal_sequences is not None:
            entropy = (
                [seed, GOAL_STREAM] if seed is not None else int(self._goal_seeds.integers(2**63))
            )
            self._goal_sequences.reset(entropy, n)

        forbidden_start = np.zeros(gm.num_cells, dtype=bool)
        forbidden_start[starts] = True
        forbidden_goal = np.zeros(gm.num_cells, dtype=bool)
        forbidden_goal[goals] = True
        obs_pos = options.get("obstacle_positions")
        obs_goal = options.get("obstacle_goals")
        self.obstacles.reset(
            self.rng,
            forbidden_start,
            forbidden_goal,
            None if obs_pos is None else self._flat(obs_pos),
            None if obs_goal is None else self._flat(obs_goal),
        )
        self.t = 0
        # Cells now and in the last steps, row 0 now: at least 2 rows, since the oscillation
        # penalty needs the cell of the step before, whatever trail the observations draw.
        self.hist = np.repeat(starts[None], max(self.config.trail_length, 1) + 1, axis=0)
        self.status = np.zeros(n, dtype=np.int8)
        self.arrival = np.full(n, -1, dtype=np.int64)
        self.waiting = np.zeros(n, dtype=np.int64)  # steps on the current cell
        self.collisions = np.zeros((3, n), dtype=np.int64)  # static, dynamic, agent
        self.episode_over = False
        self._update_path()
        return self._observe()

    def step(self, actions: np.ndarray) -> StepResult:
        """Advances one step with one action per agent.

        Args:
            actions: `(N,)` integer actions in `[0, num_actions)`; ignored for finished agents.
        """
        if self.episode_over:
            raise RuntimeError("no episode is running (not reset yet, or over); call reset() first")
        actions = self._check_actions(actions)
        cfg, rw, cells = self.config, self.config.rewards, self._num_cells
        pos = self.hist[0]
        active = self.status == ACTIVE
        # Finished agents block their cells with `finished_agents="block"`, else they are gone.
        blocking = np.ones_like(active) if self._block else active

        agent_held = np.zeros(cells, dtype=bool)
        agent_held[pos if self._block else pos[active]] = True
        obstacle_before = self.obstacles.step(self.rng, agent_held)
        obstacle_held = np.zeros(cells, dtype=bool)
        obstacle_held[obstacle_before] = True
        obstacle_held[self.obstacles.pos] = True

        act = np.where(active, actions, 0)
        if cfg.agent_conflicts == "yield":
            priority = self.rng.random(self.num_agents)
            act = yield_moves(pos, act, self._neighbours, priority, self.grid_map)
        elif cfg.agent_conflicts == "pibt":
            act = self._shield(pos, act, active, blocking, obstacle_before)
        target = self._neighbours[pos, act]  # a yielding agent's stay is its own cell
        moving = act != 0
        static_hit = moving & (target < 0)
        target = np.where(static_hit, pos, target)
        free = moving & ~static_hit
        dynamic_hit = free & obstacle_held[target]
        free &= ~dynamic_hit
        agent_hit = free & agent_held[target]
        ok = free & ~agent_hit
        vertex = ok & contested(np.where(ok, target, self._spare), cells + self.num_agents)
        agent_hit |= vertex
        ok &= ~vertex
        keys = np.where(ok, self._move_keys[pos, act], -1)
        cross_obstacle = ok & crossed(keys, self.obstacles.last_keys, cells)
        cross_agent = ok & crossed(keys, keys, cells)
        dynamic_hit |= cross_obstacle
        agent_hit |= cross_agent & ~cross_obstacle
        ok &= ~(cross_obstacle | cross_agent)
        new_pos = np.where(ok, target, pos)

        # Rewards (paper's terms; module docstring of config.RewardConfig). A term whose weight
        # is 0 is skipped: adding or subtracting 0.0 leaves the sum as it is.
        reward = np.where(moving, rw.move, rw.stay)
        reward += static_hit * rw.static_collision
        reward += dynamic_hit * rw.dynamic_collision + agent_hit * rw.agent_collision
        if rw.off_route_lambda:
            reward -= rw.off_route_lambda * self._off_route(new_pos)
        if rw.oscillation:
            reward += ((new_pos == self.hist[1]) & ok) * rw.oscillation
        reached = active & (new_pos == self.goals)
        reward += reached * rw.goal
        if rw.progress:
            gained = self.routes.distance(pos) - self.routes.distance(new_pos)
            reward += rw.progress * gained
        reward = np.where(active, reward * rw.scale, 0.0).astype(np.float32)

        self.collisions[0] += static_hit
        self.collisions[1] += dynamic_hit
        self.collisions[2] += agent_hit
        self.t += 1
        if self.lifelong:  # never finished, never out of budget
            timed_out = np.zeros_like(reached)
        else:
            timed_out = active & ~reached & (self.t >= self.budget)
            self.status[reached] = REACHED
            self.status[timed_out] = TIMED_OUT
        self.arrival[reached] = self.t
        self.goals_reached += reached
        self.waiting = np.where(new_pos == pos, self.waiting + 1, 0)
        self.hist[1:] = self.hist[:-1]
        self.hist[0] = new_pos

        if self.lifelong:
            terminated, truncated = False, self.t >= self.horizon
            if reached.any():
                self._next_goals(np.flatnonzero(reached))
        else:
            num_reached = int((self.status == REACHED).sum())
            terminated = num_reached > cfg.done_fraction * self.num_agents
            terminated |= num_reached == self.num_agents  # also when done_fraction is 1.0
            truncated = not terminated and not (self.status == ACTIVE).any()
        self.episode_over = terminated or truncated
        self.routes.update(new_pos, self.status == ACTIVE, reached | timed_out)
        self._update_path()
        grid, vector = self._observe()
        return StepResult(grid, vector, reward, reached, timed_out, terminated, truncated)

    # ----------------------------------------------------------------------------------------
    # Views of the state

    @property
    def positions(self) -> np.ndarray:
        """`(N, 2)` (row, col) of every agent now."""
        return np.stack(np.divmod(self.hist[0], self.grid_map.width), axis=1)

    @property
    def goal_positions(self) -> np.ndarray:
        """`(N, 2)` (row, col) of every agent's goal."""
        return np.stack(np.divmod(self.goals, self.grid_map.width), axis=1)

    @property
    def obstacle_positions(self) -> np.ndarray:
        """`(M, 2)` (row, col) of every dynamic obstacle now."""
        return np.stack(np.divmod(self.obstacles.pos, self.grid_map.width), axis=1)

    @property
    def active(self) -> np.ndarray:
        """`(N,)` bool, agents still acting."""
        return self.status == ACTIVE

    # Flat-cell views for policies: read-only, and they change as the world steps (copy to keep).

    @property
    def cells(self) -> np.ndarray:
        """`(N,)` flat cell (`row * W + col`) of every agent now."""
        return _read_only(self.hist[0])

    @property
    def previous_cells(self) -> np.ndarray:
        """`(N,)` flat cell of every agent one step ago (its start at step 0)."""
        return _read_only(self.hist[1])

    @property
    def neighbours(self) -> np.ndarray:
        """`(H*W, A)` the cell each action leads to from each cell, -1 if blocked (`GridMap`)."""
        return self._neighbours

    @property
    def obstacle_cells(self) -> np.ndarray:
        """`(M,)` flat cell of every dynamic obstacle now."""
        return _read_only(self.obstacles.pos)

    @property
    def previous_obstacle_cells(self) -> np.ndarray:
        """`(M,)` flat cell of every dynamic obstacle one step ago, whatever `trail_length`."""
        return _read_only(self.obstacles.trail[0])

    @property
    def obstacle_trail(self) -> np.ndarray:
        """`(T, M)` flat cells of the obstacles in the last `T = trail_length` steps, row 0 latest."""
        return _read_only(self.obstacles.trail[: self.config.trail_length])

    def route_distance(self, cells: np.ndarray) -> np.ndarray:
        """Moves left on each agent's route from `(N,)` or `(N, K)` cells (row i: agent i's)."""
        return self.routes.distance(cells)

    def metrics(self) -> dict[str, float]:
        """Episode metrics so far (final once `episode_over`).

        `success_rate`: share of agents on their goal. `collision_rate`: share of agents with at
        least one failed move. `extra_time`: mean over arrived agents of
        `(arrival step - L*) / L*`, L* the initial shortest-path length (NaN if none arrived).
        `makespan`: step of the last arrival (the episode length if some agent never arrived).
        `sum_of_costs`: sum over agents of the arrival step, or the episode length if never.

        Lifelong tasks replace the first five by `throughput`, goals reached per step (all
        agents together; POGEMA's lifelong metric), `goals_per_agent` and `goals_reached`,
        and keep `collision_rate`.
        """
        if self.lifelong:
            goals = int(self.goals_reached.sum())
            return {
                "throughput": goals / self.t if self.t else 0.0,
                "goals_per_agent": goals / self.num_agents,
                "goals_reached": float(goals),
                "collision_rate": self._collision_rate(),
                **self._common_metrics(),
            }
        reached = self.status == REACHED
        lstar = self.initial_distance
        extra = (self.arrival[reached] - lstar[reached]) / lstar[reached]
        cost = np.where(reached, self.arrival, self.t)
        return {
            "success_rate": float(reached.mean()),
            "collision_rate": self._collision_rate(),
            "extra_time": float(extra.mean()) if reached.any() else float("nan"),
            "makespan": float(cost.max()),
            "sum_of_costs": float(cost.sum()),
            **self._common_metrics(),
        }

    def _collision_rate(self) -> float:
        return float((self.collisions.sum(0) > 0).mean())

    def _common_metrics(self) -> dict[str, float]:
        """The counts of one-shot and lifelong tasks alike."""
        return {
            "episode_length": float(self.t),
            "num_agents": float(self.num_agents),
            "static_collisions": float(self.collisions[0].sum()),
            "dynamic_collisions": float(self.collisions[1].sum()),
            "agent_collisions": float(self.collisions[2].sum()),
        }

    # ----------------------------------------------------------------------------------------
    # Internals

    def _flat(self, cells: Any) -> np.ndarray:
        """`(K, 2)` rows/cols -> `(K,)` flat indices (bounds are checked by the caller)."""
        arr = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        inside = (arr >= 0).all(1) & (arr[:, 0] < self.grid_map.height)
        inside &= arr[:, 1] < self.grid_map.width
        if not inside.all():
            raise ConfigError(
                f"cell {arr[~inside][0].tolist()} is outside the "
                f"{self.grid_map.height}x{self.grid_map.width} map"
            )
        return arr[:, 0] * self.grid_map.width + arr[:, 1]

    def _sample_tasks(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        if cfg.start_placement == "centre":
            return sample_centre(
                rng, self.grid_map, self._components, self.num_agents, cfg.centre_fraction
            )
        return sample_near_goal(
            rng, self.grid_map, self._components, self.num_agents, cfg.goal_range
        )

    def _next_goals(self, who: np.ndarray) -> None:
        """Lifelong tasks: agents `who`, on their goals now, get their next goals.

        Their routes, initial distance (the observation's progress entry) and nominal budget
        (its time entry; nobody times out) start over from here, as at a reset.
        """
        assert self._goal_sequences is not None
        goals = self.goals.copy()  # a new array: views handed out keep the goals they showed
        goals[who] = self._goal_sequences.next_goals(who, self.goals[who])
        self.goals = goals
        self.routes.retarget(who, goals[who])
        distance = self.routes.distance(self.hist[0])[who].astype(np.int64)
        self.initial_distance[who] = distance
        self.budget[who] = np.maximum(1, np.ceil(self.config.budget_factor * distance))
        self.goal_start[who] = self.t

    def _check_actions(self, actions: Any) -> np.ndarray:
        return check_actions(
            actions,
            (self.num_agents,),
            self.num_actions,
            "actions",
            f" ({self.config.connectivity}-connected moves + stay)",
        )

    def _shield(
        self,
        pos: np.ndarray,
        proposed: np.ndarray,
        active: np.ndarray,
        blocking: np.ndarray,
        obstacle_before: np.ndarray,
    ) -> np.ndarray:
        """`(N,)` actions of `agent_conflicts="pibt"` for the `(N,)` proposed ones."""
        cand = self._neighbours[pos]
        remaining = self.routes.distance(np.where(cand >= 0, cand, pos[:, None]))
        preference = -remaining.astype(np.float64)
        preference[:, 0] += 0.5  # staying ranks between closer moves and ones that gain nothing
        preference[self._idx, proposed] = np.inf
        blocked = np.zeros(self.grid_map.num_cells, dtype=bool)
        blocked[obstacle_before] = True
        blocked[pos[blocking & ~active]] = True
        priority = slack_priority(
            self.budget - self.t, self.routes.distance(pos), self.rng.random(self.num_agents)
        )
        return pibt_actions(
            pos, preference, priority, self._neighbours, self.grid_map, blocked, active
        )

    def _update_path(self) -> None:
        """Guidance paths from the current cells: `(N, K + 1)` flat cells, column 0 = now."""
        k = self.config.guidance_length
        path = np.empty((self.num_agents, k + 1), dtype=np.int64)
        path[:, 0] = self.hist[0]
        for step in range(k):
            path[:, step + 1] = self.routes.next_cell(path[:, step])
        self._path = path

    def _off_route(self, new_pos: np.ndarray) -> np.ndarray:
        """`(N,)` Euclidean distance from each new cell to the path shown at the last step."""
        rows, cols = self.grid_map.cell_rows, self.grid_map.cell_cols
        d2 = (rows[self._path] - rows[new_pos][:, None]) ** 2
        d2 += (cols[self._path] - cols[new_pos][:, None]) ** 2
        return np.sqrt(d2.min(axis=1))

    def _observe(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        active = self.status == ACTIVE
        frozen_blocking = ~active if self._block else np.zeros_like(active)
        remaining = self.routes.distance(self.hist[0])
        progress = remaining / np.maximum(self.initial_distance, 1)
        # np.clip's Python wrapper costs more than these two ufuncs (the same values: no NaN,
        # the budget is at least 1).
        time_left = np.minimum(
            np.maximum((self.budget - (self.t - self.goal_start)) / self.budget, 0.0), 1.0
        )
        lags = cfg.trail_length
        forecast = None
        if self.forecast is not None:
            forecast = self._forecast_layer(active, frozen_blocking)
        self.last_observation = self.observer.build(
            self.hist[: lags + 1],
            active,
            frozen_blocking,
            self.obstacles.pos,
            self.obstacles.trail[:lags],
            self._path,
            progress,
            time_left,
            self.waiting,
            forecast,
            active_only=not self.observe_finished,
        )
        return self.last_observation

    def _forecast_layer(self, active: np.ndarray, frozen_blocking: np.ndarray) -> np.ndarray:
        """`(H*W,)` float32: the forecast occupancy, nearer steps weighted higher (observations)."""
        held = np.zeros(self.grid_map.num_cells, dtype=bool)
        held[self.hist[0][active | frozen_blocking]] = True
        held[self.obstacles.pos] = True
        occupancy = self.forecast.occupancy(self.obstacles.pos, self.obstacles.trail[0], held)
        k = occupancy.shape[0]
        weights = (1.0 - np.arange(k, dtype=np.float32) / k)[:, None]
        return (occupancy * weights).max(axis=0)
