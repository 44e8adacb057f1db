"""RLlib `MultiAgentEnv` front-ends of the grid world, and their Tune registration.

Two views of the same `GridWorld` core:

* `TeamMAPFEnv`: all robots of a world are ONE RLlib agent, `"team"`, with `(N, ...)` observations
  and a `MultiDiscrete([A] * N)` action. This is the layout AB-Mapper / Mapper's centralised
  modules need (one forward pass sees every robot of an env step, rows in agent order). RLlib
  rejects vector rewards, so the scalar reward is the team mean (or sum) and the per-robot rewards
  and done flags travel in `infos["team"]`.
* `PerAgentMAPFEnv`: one RLlib agent per robot (`agent_0..agent_{N-1}`), so stock RLlib
  algorithms (PPO with a shared policy) run on it unchanged.

Both wrap the same core, so the same seed and the same actions give the same trajectory.

RLlib 2.60 details these classes follow (see `ray/rllib/env/multi_agent_env.py`,
`multi_agent_env_runner.py`, `multi_agent_episode.py`):

* `observation_spaces` / `action_spaces` are exhaustive dicts over `possible_agents`; the vector
  env and the episodes read spaces from them, not from `observation_space`.
* `super().__init__()` must run: the env checker silently skips envs without `_agent_ids`.
* An agent that finishes stays in `agents` until the next `step()`; the checker compares the ids
  of a step's return dicts with `agents` *after* the step.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from ray.rllib.env.env_context import EnvContext
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from rllib_abmapper.env.config import MAX_MAP_SIDE, ConfigError
from rllib_abmapper.env.episode_sampling import SAMPLING_KEY, EpisodeSampler
from rllib_abmapper.env.grid_world import ACTIVE, REACHED, GridWorld, StepResult, check_actions
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.team_form import (
    AGENT_DONES,
    AGENT_REACHED,
    AGENT_REWARDS,
    EPISODE_METRICS,
    EXPERT_ACTIONS,
    GRID,
    TEAM_ID,
    VECTOR,
    StepReturn,
    become_team_env,
    team_actions,
    team_observation,
    team_observation_space,
    team_reset_return,
    team_reward,
    team_step_return,
)

#: `infos["team"]` key of the episode's real team size (with `episode_sampling`).
NUM_AGENTS = "num_agents"

#: The single RLlib agent id of `TeamMAPFEnv` (`team_form.TEAM_ID`; kept for old imports).
TEAM_AGENT_ID = TEAM_ID

__all__ = ["TEAM_AGENT_ID", "PerAgentMAPFEnv", "TeamMAPFEnv", "team_observation"]

EnvConfigLike = Mapping[str, Any] | EnvContext | None


def _per_copy_seed(config: EnvConfigLike) -> EnvConfigLike:
    """Gives each EnvRunner and vector sub-env its own seed stream derived from `seed`.

    RLlib builds every copy of an env from the same `env_config`; a fixed `seed` would otherwise
    make all copies play the same episodes. Copies are told apart by `EnvContext.worker_index`
    and `vector_index`; a plain dict (a user's own env) keeps its seed unchanged.
    """
    if not isinstance(config, EnvContext) or config.get("seed") is None:
        return config
    if config.worker_index == 0 and config.vector_index == 0:
        return config
    mixed = np.random.SeedSequence([int(config["seed"]), config.worker_index, config.vector_index])
    return {**config, "seed": int(mixed.generate_state(1)[0])}


class _MAPFEnvBase(MultiAgentEnv):
    """What both front-ends share: the core world and the reset-before-step guard."""

    def __init__(self, config: EnvConfigLike = None):
        # The world first: a bad env_config raises ConfigError before RLlib state is touched.
        self.world = GridWorld(_per_copy_seed(config))
        super().__init__()
        self._needs_reset = True

    def _check_running(self) -> None:
        if self._needs_reset:
            # Before its first reset the core has no state and would fail with an AttributeError.
            raise RuntimeError(
                f"{type(self).__name__}.step(): no episode is running; call reset() first"
            )

    def _step_world(self, actions: np.ndarray) -> StepResult:
        self._check_running()
        out = self.world.step(actions)
        self._needs_reset = out.terminated or out.truncated
        return out


class TeamMAPFEnv(_MAPFEnvBase):
    """All robots of one world as a single RLlib agent, `"team"`.

    Observation (`Dict`): `grid` `(N, C, V, V)` in [0, 1], `vector` `(N, D)`, `positions`
    `(N, 2)` (row, col) of each robot, `alive` `(N,)` (1.0 while the robot still acts). All
    float32. Action: `MultiDiscrete([A] * N)`; actions of finished robots are ignored.

    Reward: the mean (or, with `team_reward="sum"`, the sum) of the per-robot rewards over the
    robots that were active before the step. `infos["team"]` carries `agent_rewards` `(N,)`
    float32, `agent_dones` `(N,)` bool (reached or timed out, cumulative), `agent_reached` `(N,)`
    bool (cumulative, so `agent_dones & ~agent_reached` are the timed-out robots) and, on the last
    step, `episode_metrics` (`GridWorld.metrics()`). Reset infos carry the same arrays (zeros) so
    every info of an episode has the same keys. With `tasks: lifelong` every robot stays alive
    (`agent_dones` and `agent_reached` stay False; a reached goal shows in `agent_rewards`) and
    the episode is truncated at the horizon. With `expert_actions: true` every info also has
    `expert_actions` `(N,)` int64: the action LRA* (`LRAStarPolicy`, its agitation grown by the
    steps each robot actually stood) takes for the observation returned with it, the labels of
    ABMapper's imitation term. The expert draws from its own generator, so the episodes are the
    same with and without it.

    With `episode_sampling` (`env/episode_sampling.py`) each reset draws the episode's settings
    (team size, obstacles, map) from a generator seeded by `seed`; every array above has the
    largest drawn team size `N` rows, rows past the episode's `num_agents` (also in every info)
    are padding: `alive` 0, `agent_rewards` 0, `agent_dones` True, their actions ignored. The
    drawn worlds' observers write the padded grid and vector themselves (so `world.last_observation`
    has the `N` rows too).

    Args:
        config: an `env_config` dict (RLlib passes an `EnvContext`), merged over its scenario.

    Raises:
        ConfigError: the config names an unknown key or an impossible value.
    """

    def __init__(self, config: EnvConfigLike = None):
        config = _per_copy_seed(config)
        self._sampler: EpisodeSampler | None = None
        if config is not None and config.get(SAMPLING_KEY) is not None:
            self._sampler = EpisodeSampler(config)
            config = {**self._sampler.base, **self._sampler.largest_setting()}
        super().__init__(config)
        world = self.world
        obs = world.observer
        c, v = obs.num_channels, obs.size
        if self._sampler is None:
            n = world.num_agents
            extent = float(max(world.grid_map.height, world.grid_map.width))
        else:
            # Fixed spaces over every drawn episode: the largest team, positions on any map.
            n, extent = self._sampler.max_agents, float(MAX_MAP_SIDE)
        #: Rows of every observation and info array (the padded team size).
        self.team_size = n
        # A padding row's vector: the point of the vector space nearest 0 (the observer pads
        # with 0, so it is written only where 0 lies outside the bounds).
        self._pad_vector = np.clip(0.0, obs.vector_low, obs.vector_high).astype(np.float32)
        self._pad_vector_nonzero = bool(self._pad_vector.any())
        # Padding rows per episode team size: ([(obs key, rows)], [(info key, rows)]).
        self._pad_rows: dict[int, tuple[list[tuple[str, np.ndarray]], ...]] = {}
        space = team_observation_space(
            n, c, v, obs.vector_low, obs.vector_high, position_bounds=(0.0, extent)
        )
        become_team_env(self, space, n, world.num_actions)
        self._expert: LRAStarPolicy | None = None
        if world.config.expert_actions:
            seed = world.config.seed
            self._expert = LRAStarPolicy(
                # On the world's yielding rule the world settles contests; under the paper's
                # rule the expert yields as LRA* does when it drives the robots.
                yield_to_priority=world.config.agent_conflicts == "fail",
                seed=None if seed is None else seed + 1,
                blocked_steps="world",
            )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Starts an episode.

        Args:
            seed: re-seeds the world (same seed, same episode).
            options: scripted episodes, passed to `GridWorld.reset` (`starts`, `goals`, ...).

        Returns:
            `({"team": obs}, {"team": info})`.
        """
        super().reset(seed=seed, options=options)  # seeds gym's np_random for API parity
        world_seed = seed
        if self._sampler is not None:
            if options:
                raise ConfigError(
                    f"reset options: scripted episodes need a fixed setting; drop "
                    f"env_config.{SAMPLING_KEY} or the options"
                )
            # Every draw, the world's episode included, follows the sampler's generator.
            self.world, world_seed, _ = self._sampler.next_episode(seed)
            # The world's observer writes the padded grid and vector arrays itself.
            self.world.observer.rows = self.team_size
        grid, vector = self.world.reset(seed=world_seed, options=options)
        if self._expert is not None and world_seed is not None:
            # The same seed gives the same labels too, not only the same episode.
            self._expert.rng = np.random.default_rng([world_seed, 1])
        self._needs_reset = False
        n = self.world.num_agents
        info = {
            AGENT_REWARDS: np.zeros(n, np.float32),
            AGENT_DONES: np.zeros(n, bool),
            AGENT_REACHED: np.zeros(n, bool),
        }
        self._add_expert_actions(info)
        obs = team_observation(self.world, grid, vector)
        return team_reset_return(*self._padded(obs, info))

    def step(self, action_dict: Mapping[str, Any]) -> StepReturn:
        """Advances the world one step with one action per robot.

        Args:
            action_dict: `{"team": (N,) ints in [0, A)}`.

        Returns:
            `(obs, rewards, terminateds, truncateds, infos)`, each keyed by `"team"`; the done
            dicts also carry `"__all__"`.

        Raises:
            ValueError: `"team"` is missing, another key is present, or the action has the wrong
                shape, type or range.
        """
        world = self.world
        self._check_running()
        # Padding rows' actions are checked for range, then dropped.
        actions = team_actions(action_dict, self.team_size, world.num_actions)
        actions = actions[: world.num_agents]
        was_active = world.status == ACTIVE
        out = self._step_world(actions)

        # Finished robots' rewards are 0 in the core.
        reward = team_reward(out.rewards, was_active, world.config.team_reward)
        info: dict[str, Any] = {
            AGENT_REWARDS: out.rewards.astype(np.float32),
            AGENT_DONES: world.status != ACTIVE,
            AGENT_REACHED: world.status == REACHED,
        }
        if world.episode_over:
            info[EPISODE_METRICS] = world.metrics()
        self._add_expert_actions(info)
        obs, info = self._padded(team_observation(world, out.grid, out.vector), info)
        return team_step_return(obs, reward, bool(out.terminated), bool(out.truncated), info)

    def _padded(
        self, obs: dict[str, np.ndarray], info: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """`obs` and `info` with `team_size` rows: the episode's robots, then padding rows."""
        if self._sampler is None:
            return obs, info
        n, size = self.world.num_agents, self.team_size
        info[NUM_AGENTS] = n
        if n == size:
            return obs, info
        pads = self._pad_rows.get(n)
        if pads is None:
            # Padding: position (0, 0), alive 0, reward 0, done; made once per team size, not
            # every step (measured: 15% of a step when rebuilt each time). The grid and vector
            # come padded from the observer (`ObservationBuilder.rows`): copying the grid onto
            # its padding cost 6% of a step. Every obs and info of an env has the same keys.
            fills = {AGENT_DONES: True}
            pads = self._pad_rows[n] = tuple(
                [
                    (key, np.full((size - n, *v.shape[1:]), fills.get(key, 0), v.dtype))
                    for key, v in part.items()
                    if isinstance(v, np.ndarray) and len(v) == n
                ]
                for part in (obs, info)
            )
        if self._pad_vector_nonzero:
            obs[VECTOR][n:] = self._pad_vector
        for part, part_pads in zip((obs, info), pads, strict=True):
            for key, pad in part_pads:
                part[key] = np.concatenate((part[key], pad))
        return obs, info

    def _add_expert_actions(self, info: dict[str, Any]) -> None:
        if self._expert is None:
            return
        world = self.world
        # After the last step no action is taken: zeros keep the keys of every info the same.
        info[EXPERT_ACTIONS] = (
            np.zeros(world.num_agents, np.int64) if world.episode_over else self._expert.act(world)
        )


class PerAgentMAPFEnv(_MAPFEnvBase):
    """One RLlib agent per robot, `agent_0..agent_{N-1}`, for stock RLlib algorithms.

    Observation: `Dict(grid=(C, V, V), vector=(D,))`, or with `flatten_observations=True` a flat
    float32 `Box` of `C * V * V + D` (grid flattened, then vector) so stock MLP encoders apply.
    Action: `Discrete(A)`.

    A robot that reaches its goal is `terminated`, one that runs out of steps `truncated`, in that
    step; it leaves `agents` at the next `step()` and gets no further observations. With
    `tasks: lifelong` no robot leaves: a robot on its goal gets the next one, and every robot is
    truncated at the horizon. When the
    episode ends, every robot still present gets its final observation, terminated if it reached
    its goal and truncated otherwise, and `"__all__"` follows the world. Robots missing from an
    action dict stay where they are (action 0). Infos are `{}`, except at the last step where each
    present robot's info holds `episode_metrics`.

    Args:
        config: an `env_config` dict (RLlib passes an `EnvContext`), merged over its scenario.

    Raises:
        ConfigError: the config names an unknown key or an impossible value.
    """

    def __init__(self, config: EnvConfigLike = None):
        super().__init__(config)
        world = self.world
        if world.config.expert_actions:
            raise ConfigError(
                "expert_actions: only the team env (abmapper_team, TeamMAPFEnv) adds expert "
                "labels to its infos; allowed here: false"
            )
        if world.config.episode_sampling is not None:
            raise ConfigError(
                f"{SAMPLING_KEY}: only the team env (abmapper_team, TeamMAPFEnv) draws settings "
                "per episode (its agent set is fixed); allowed here: unset"
            )
        obs = world.observer
        c, v = obs.num_channels, obs.size
        self.flatten = bool(world.config.flatten_observations)
        if self.flatten:
            space: gym.Space = gym.spaces.Box(
                np.concatenate([np.zeros(c * v * v, np.float32), obs.vector_low]),
                np.concatenate([np.ones(c * v * v, np.float32), obs.vector_high]),
                dtype=np.float32,
            )
        else:
            space = gym.spaces.Dict(
                {
                    GRID: gym.spaces.Box(0.0, 1.0, (c, v, v), np.float32),
                    VECTOR: gym.spaces.Box(
                        obs.vector_low.astype(np.float32),
                        obs.vector_high.astype(np.float32),
                        dtype=np.float32,
                    ),
                }
            )
        self.possible_agents = [f"agent_{i}" for i in range(world.num_agents)]
        self.agents = list(self.possible_agents)
        self._index = {aid: i for i, aid in enumerate(self.possible_agents)}
        # One space object per id; the spaces are immutable in practice, so sharing is fine.
        self.observation_spaces = dict.fromkeys(self.possible_agents, space)
        self.action_spaces = dict.fromkeys(
            self.possible_agents, gym.spaces.Discrete(world.num_actions)
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Starts an episode; every robot is present.

        Args:
            seed: re-seeds the world (same seed, same episode).
            options: scripted episodes, passed to `GridWorld.reset` (`starts`, `goals`, ...).

        Returns:
            `(obs, infos)` keyed by every agent id.
        """
        super().reset(seed=seed, options=options)
        grid, vector = self.world.reset(seed=seed, options=options)
        self._needs_reset = False
        self.agents = list(self.possible_agents)
        obs = self._obs(grid, vector, range(self.world.num_agents))
        return obs, {aid: {} for aid in self.agents}

    def step(self, action_dict: Mapping[str, Any]) -> StepReturn:
        """Advances the world one step.

        Args:
            action_dict: `{agent_id: int in [0, A)}` for (a subset of) the present robots;
                missing robots stay in place.

        Returns:
            `(obs, rewards, terminateds, truncateds, infos)` for the robots that were active before
            the step; the done dicts also carry `"__all__"`.

        Raises:
            ValueError: an unknown or already finished agent id, or a bad action value.
        """
        world = self.world
        self._check_running()
        # Robots that finished at the previous step leave now, not then (RLlib's env checker
        # and episodes expect a done agent to still be listed right after its last step).
        active = world.status == ACTIVE
        self.agents = [aid for aid in self.possible_agents if active[self._index[aid]]]

        actions = np.zeros(world.num_agents, np.int64)
        for aid, value in action_dict.items():
            i = self._index.get(aid)
            if i is None:
                raise ValueError(
                    f"actions: unknown agent id {aid!r}; allowed: agent_0..agent_"
                    f"{world.num_agents - 1}"
                )
            if not active[i]:
                raise ValueError(
                    f"actions[{aid!r}]: the agent already finished (reached its goal or ran "
                    "out of steps) and left the episode; send actions only for agents whose "
                    "last terminated and truncated flags were False"
                )
            actions[i] = check_actions(value, (), world.num_actions, f"actions[{aid!r}]")

        out = self._step_world(actions)
        stepped = np.flatnonzero(active)
        over = bool(out.terminated or out.truncated)
        obs = self._obs(out.grid, out.vector, stepped)
        rewards, terminateds, truncateds, infos = {}, {}, {}, {}
        metrics = world.metrics() if over else None
        # Reached and done: with lifelong tasks a robot on its goal goes on to the next one.
        arrived = out.reached & (world.status == REACHED)
        for i in stepped:
            aid = self.possible_agents[i]
            rewards[aid] = float(out.rewards[i])
            terminateds[aid] = bool(arrived[i])
            # At the end of the episode, robots still on their way are cut off: truncated.
            truncateds[aid] = bool(out.timed_out[i] or (over and not arrived[i]))
            infos[aid] = {} if metrics is None else {EPISODE_METRICS: dict(metrics)}
        terminateds["__all__"] = bool(out.terminated)
        truncateds["__all__"] = bool(out.truncated)
        return obs, rewards, terminateds, truncateds, infos

    def _obs(self, grid: np.ndarray, vector: np.ndarray, rows: Any) -> dict[str, Any]:
        ids = self.possible_agents
        if self.flatten:
            flat = np.concatenate([grid.reshape(grid.shape[0], -1), vector], axis=1)
            return {ids[i]: flat[i] for i in rows}
        return {ids[i]: {GRID: grid[i], VECTOR: vector[i]} for i in rows}
