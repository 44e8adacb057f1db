"""`TeamWrapper`: any RLlib `MultiAgentEnv` with image observations, in the form ABMapper trains on.

The AB-Mapper module reads one RLlib agent, `"team"`, whose observation holds every agent of an
env step (`TeamMAPFEnv`'s layout), and the learner reads per-agent rewards and done flags from
`infos["team"]` (`per_agent_targets`). This wrapper builds that form around another env:

* Slots: agent `possible_agents[i]` always sits in row `i`; `max_agents` (default: the number of
  possible agents) fixes `N`. `alive` is 1 for the agents that act next; an agent that finished
  at this step keeps its final observation with `alive = 0` (its value may bootstrap from it),
  and rows of agents absent from the step (not joined yet, gone) are zeros, so agents may join
  and leave mid-episode.
* Observations: each agent's space must be the same `Box` of rank 2 `(H, W)` or 3, channels
  first `(C, H, W)` or last `(H, W, C)`. `image_layout="auto"` takes the axis strictly smaller
  than the other two as the channels (first or last); pass `"chw"` or `"hwc"` when the shape does
  not tell. Finite bounds are scaled to [0, 1] (a uint8 image becomes `x / 255`); a window that is
  not square is zero-padded to `V = max(H, W)` (the encoders expect square windows).
* `vector` `(N, 1)` is the alive flag (the images carry the information); `positions` `(N, 2)`
  come from `infos[agent][position_key]` (row, col) when the env puts them there, else agent `i`
  sits at `(0, i)`, so the critic's z nearest are its slot neighbours.
* Actions: every agent's space must be the same `Discrete(n, start)`; the team action is
  `MultiDiscrete([n] * N)` and only acting agents' entries are sent to the env.
* Rewards: the team reward is the mean (or, with `team_reward="sum"`, the sum) over the agents
  that acted; `infos["team"]` has `agent_rewards` `(N,)` and `agent_dones` `(N,)` (True where a
  row is not acting: not joined, finished, left; an agent cut off only by the end of the whole
  episode stays False so its value bootstraps), plus `agent_alive` `(N,)`.
* Expert labels (optional, for ABMapper's `imitation_coeff`): with `expert_key`, every acting
  agent's info must hold an action of its `Discrete` space under that key (the action an expert
  of your own takes for the observation returned with it); they become `expert_actions` `(N,)`
  in `infos["team"]`, zeros in rows that do not act.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from rllib_abmapper.team_form import (
    AGENT_ALIVE,
    AGENT_DONES,
    AGENT_REWARDS,
    ALIVE,
    EXPERT_ACTIONS,
    GRID,
    POSITIONS,
    TEAM_ID,
    TEAM_REWARDS,
    VECTOR,
    StepReturn,
    become_team_env,
    team_actions,
    team_observation_space,
    team_reset_return,
    team_reward,
    team_step_return,
)

#: The single RLlib agent id of the wrapped env (`team_form.TEAM_ID`; kept for old imports).
TEAM_AGENT_ID = TEAM_ID
IMAGE_LAYOUTS = ("auto", "chw", "hwc")

__all__ = ["IMAGE_LAYOUTS", "TEAM_AGENT_ID", "TEAM_REWARDS", "TeamWrapper", "register_team_env"]


def _space_of(env: MultiAgentEnv, agent_id: Any, kind: str) -> gym.Space:
    """One agent's observation or action space (`kind`), for envs with any of RLlib's APIs."""
    spaces = getattr(env, f"{kind}_spaces", None)
    if isinstance(spaces, Mapping) and agent_id in spaces:
        return spaces[agent_id]
    # RLlib's ParallelPettingZooEnv lists only the agents present at its first reset; ask the
    # PettingZoo env itself, which knows every possible agent.
    par_env = getattr(env, "par_env", None)
    if par_env is not None:
        return getattr(par_env, f"{kind}_space")(agent_id)
    return getattr(env, f"get_{kind}_space")(agent_id)


def _possible_agents(env: MultiAgentEnv) -> list[Any]:
    par_env = getattr(env, "par_env", None)
    agents = list(getattr(par_env, "possible_agents", None) or env.possible_agents or [])
    if not agents:
        raise ValueError(
            f"TeamWrapper: {type(env).__name__}.possible_agents is empty; the wrapper gives each "
            "possible agent a fixed row, so the env must list every agent id up front"
        )
    return agents


def _image_layout(agent_id: Any, space: gym.spaces.Box, layout: str) -> str:
    """`"hw"`, `"chw"` or `"hwc"` of an image space (module docstring)."""
    if len(space.shape) == 2:
        return "hw"
    if layout != "auto":
        return layout
    a, b, c = space.shape
    if c < min(a, b):
        return "hwc"
    if a < min(b, c):
        return "chw"
    raise ValueError(
        f"TeamWrapper: agent {agent_id!r}: cannot tell the channel axis of observation space "
        f"{space}; pass image_layout='chw' (channels, height, width) or 'hwc'"
    )


class TeamWrapper(MultiAgentEnv):
    """Turns a multi-agent env with image observations into ABMapper's team form.

    Observation of the single agent `"team"` (`Dict`, float32): `grid` `(N, C, V, V)`, `vector`
    `(N, 1)`, `positions` `(N, 2)`, `alive` `(N,)`. Action: `MultiDiscrete([n] * N)`. See the
    module docstring for slots, conversion and rewards.

    Args:
        env: an RLlib `MultiAgentEnv` (e.g. `ParallelPettingZooEnv(pettingzoo_env)`).
        image_layout: `"auto"`, `"chw"` or `"hwc"` for rank-3 observations.
        position_key: info key of an agent's `(row, col)`; missing keys fall back to slots.
        team_reward: `"mean"` or `"sum"` over the agents that acted.
        max_agents: rows `N`; at least the number of possible agents (more pads further with
            rows that never act). An ABMapper module acts for any `N`, whatever team size it was
            trained with, so this need not match the training's.
        expert_key: info key of an acting agent's expert action (module docstring); None for no
            labels.

    Raises:
        ValueError: an agent's observation space is not an image `Box`, or differs from the
            others' (naming the agent and the space); the same for action spaces; bad arguments.
    """

    def __init__(
        self,
        env: MultiAgentEnv,
        *,
        image_layout: str = "auto",
        position_key: str = "position",
        team_reward: str = "mean",
        max_agents: int | None = None,
        expert_key: str | None = None,
    ):
        if image_layout not in IMAGE_LAYOUTS:
            raise ValueError(f"image_layout: {image_layout!r} is not one of {IMAGE_LAYOUTS}")
        if team_reward not in TEAM_REWARDS:
            raise ValueError(f"team_reward: {team_reward!r} is not one of {TEAM_REWARDS}")
        super().__init__()
        self.env = env
        self.agent_ids = _possible_agents(env)
        self._slot = {aid: i for i, aid in enumerate(self.agent_ids)}
        n = len(self.agent_ids) if max_agents is None else int(max_agents)
        if n < len(self.agent_ids):
            raise ValueError(
                f"max_agents: {max_agents} is fewer than the env's {len(self.agent_ids)} "
                "possible agents"
            )
        self.team_size, self.position_key, self.team_reward = n, position_key, team_reward
        self.expert_key = expert_key
        self._check_spaces(image_layout)

        c, h, w = self.image_shape
        v = max(h, w)
        self._pad = ((v - h) // 2, (v - h + 1) // 2, (v - w) // 2, (v - w + 1) // 2)
        grid_bounds = (0.0, 1.0) if self._scale is not None else (-np.inf, np.inf)
        space = team_observation_space(n, c, v, np.zeros(1), np.ones(1), grid_bounds=grid_bounds)
        become_team_env(self, space, n, self.num_actions)
        self._acting: list[Any] = []
        self._needs_reset = True

    def _check_spaces(self, image_layout: str) -> None:
        first_id = self.agent_ids[0]
        first_obs = _space_of(self.env, first_id, "observation")
        first_act = _space_of(self.env, first_id, "action")
        for aid in self.agent_ids:
            obs = _space_of(self.env, aid, "observation")
            if not isinstance(obs, gym.spaces.Box) or len(obs.shape) not in (2, 3):
                raise ValueError(
                    f"TeamWrapper: agent {aid!r}: observation space {obs} is not an image; "
                    "allowed: Box of shape (H, W), (C, H, W) or (H, W, C)"
                )
            if obs.shape != first_obs.shape or not (
                np.array_equal(obs.low, first_obs.low) and np.array_equal(obs.high, first_obs.high)
            ):
                raise ValueError(
                    f"TeamWrapper: agent {aid!r}: observation space {obs} differs from agent "
                    f"{first_id!r}'s {first_obs}; all agents must share one image space"
                )
            act = _space_of(self.env, aid, "action")
            if not isinstance(act, gym.spaces.Discrete):
                raise ValueError(  # noqa: TRY004 (one error type for every bad space)
                    f"TeamWrapper: agent {aid!r}: action space {act} is not Discrete; allowed: "
                    "Discrete(n) shared by all agents"
                )
            if (act.n, act.start) != (first_act.n, first_act.start):
                raise ValueError(
                    f"TeamWrapper: agent {aid!r}: action space {act} differs from agent "
                    f"{first_id!r}'s {first_act}; all agents must share one Discrete space"
                )
        self.layout = _image_layout(first_id, first_obs, image_layout)
        shape = first_obs.shape
        if self.layout == "hw":
            self.image_shape = (1, *shape)
        elif self.layout == "hwc":
            self.image_shape = (shape[2], shape[0], shape[1])
        else:
            self.image_shape = tuple(shape)
        self.num_actions, self.action_start = int(first_act.n), int(first_act.start)
        low, high = (
            self._to_chw(b[None].astype(np.float64))[0] for b in (first_obs.low, first_obs.high)
        )
        if np.isfinite(low).all() and np.isfinite(high).all():
            span = high - low
            # Constant cells (span 0) map to 0 instead of dividing by zero.
            self._scale = (low, np.where(span > 0, 1.0 / np.where(span > 0, span, 1.0), 0.0))
        else:
            self._scale = None

    def _to_chw(self, images: np.ndarray) -> np.ndarray:
        """`(K, *agent shape)` -> `(K, C, H, W)`."""
        if self.layout == "hw":
            return images[:, None]
        if self.layout == "hwc":
            return images.transpose(0, 3, 1, 2)
        return images

    # -- the MultiAgentEnv API ---------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Resets the wrapped env; returns `({"team": obs}, {"team": info})`."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self._needs_reset = False
        team_obs, alive = self._team_obs(obs, infos or {}, {}, {})
        info = {
            AGENT_REWARDS: np.zeros(self.team_size, np.float32),
            AGENT_DONES: ~alive,
            AGENT_ALIVE: alive,
        }
        self._add_expert_actions(info, infos or {})
        return team_reset_return(team_obs, info)

    def step(self, action_dict: Mapping[str, Any]) -> StepReturn:
        """Sends the acting agents' entries of the `(N,)` team action to the wrapped env.

        Raises:
            RuntimeError: no episode is running.
            ValueError: the action dict has other keys than `"team"`, or a bad action.
        """
        if self._needs_reset:
            raise RuntimeError("TeamWrapper.step(): no episode is running; call reset() first")
        actions = team_actions(action_dict, self.team_size, self.num_actions)
        acting = self._acting
        slots = np.array([self._slot[aid] for aid in acting], np.int64)
        values = (actions[slots] + self.action_start).tolist()
        obs, rewards, terminateds, truncateds, infos = self.env.step(
            dict(zip(acting, values, strict=True))
        )
        terminated = bool(terminateds.get("__all__", False))
        truncated = bool(truncateds.get("__all__", False))
        team_obs, alive = self._team_obs(obs, infos or {}, terminateds, truncateds)

        agent_rewards = np.zeros(self.team_size, np.float32)
        rewarded = [aid for aid in rewards if aid in self._slot]
        agent_rewards[[self._slot[aid] for aid in rewarded]] = [rewards[a] for a in rewarded]
        reward = team_reward(agent_rewards, slots, self.team_reward)
        dones = ~alive
        if truncated and not terminated:
            # Cut off by the end of the whole episode: bootstrap from the last observation.
            cut = [
                self._slot[aid]
                for aid in acting
                if truncateds.get(aid, False) and not terminateds.get(aid, False)
            ]
            dones[cut] = False
        info = {AGENT_REWARDS: agent_rewards, AGENT_DONES: dones, AGENT_ALIVE: alive}
        self._add_expert_actions(info, infos or {})
        self._needs_reset = terminated or truncated
        return team_step_return(team_obs, reward, terminated, truncated, info)

    def _team_obs(
        self,
        obs: Mapping[Any, Any],
        infos: Mapping[Any, Any],
        terminateds: Mapping[Any, Any],
        truncateds: Mapping[Any, Any],
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The team observation of the agents in `obs`, and the `(N,)` bool alive mask."""
        n = self.team_size
        ids = list(obs)
        unknown = [aid for aid in ids if aid not in self._slot]
        if unknown:
            raise ValueError(
                f"TeamWrapper: agents {unknown} are not in the env's possible_agents "
                f"{self.agent_ids}; every agent needs a row fixed at construction"
            )
        slots = np.array([self._slot[aid] for aid in ids], np.int64)
        c, h, w = self.image_shape
        grid = np.zeros((n, c, h, w), np.float32)
        if ids:
            images = np.stack([np.asarray(obs[aid]) for aid in ids]).astype(np.float32)
            expected = _space_of(self.env, ids[0], "observation").shape
            if images.shape[1:] != tuple(expected):
                raise ValueError(
                    f"TeamWrapper: observations of shape {images.shape[1:]} for agents {ids}; "
                    f"the observation space says {tuple(expected)}"
                )
            images = self._to_chw(images)  # (K, C, H, W)
            if self._scale is not None:
                low, inv_span = self._scale
                images = np.clip((images - low) * inv_span, 0.0, 1.0)
            grid[slots] = images
        top, bottom, left, right = self._pad
        if top or bottom or left or right:
            grid = np.pad(grid, ((0, 0), (0, 0), (top, bottom), (left, right)))

        finished = np.array(
            [bool(terminateds.get(aid, False) or truncateds.get(aid, False)) for aid in ids], bool
        )
        alive = np.zeros(n, bool)
        alive[slots[~finished]] = True
        self._acting = [aid for aid, done in zip(ids, finished, strict=True) if not done]

        positions = np.stack([np.zeros(n), np.arange(n)], axis=1).astype(np.float32)
        for aid in ids:
            info = infos.get(aid)
            if isinstance(info, Mapping) and self.position_key in info:
                positions[self._slot[aid]] = np.asarray(info[self.position_key], np.float32)
        return (
            {
                GRID: grid,
                VECTOR: alive[:, None].astype(np.float32),
                POSITIONS: positions,
                ALIVE: alive.astype(np.float32),
            },
            alive,
        )

    def _add_expert_actions(self, info: dict[str, Any], infos: Mapping[Any, Any]) -> None:
        """Puts the acting agents' expert actions into the team info as `(N,)` int64."""
        if self.expert_key is None:
            return
        labels = np.zeros(self.team_size, np.int64)
        for aid in self._acting:
            agent_info = infos.get(aid)
            if not isinstance(agent_info, Mapping) or self.expert_key not in agent_info:
                raise ValueError(
                    f"TeamWrapper: expert_key {self.expert_key!r}: the info of acting agent "
                    f"{aid!r} has no such entry; every acting agent needs a label (an action "
                    "of its Discrete space)"
                )
            value = int(agent_info[self.expert_key]) - self.action_start
            if not 0 <= value < self.num_actions:
                raise ValueError(
                    f"TeamWrapper: expert_key {self.expert_key!r} of agent {aid!r}: "
                    f"{agent_info[self.expert_key]!r} is not an action in "
                    f"{self.action_start}..{self.action_start + self.num_actions - 1}"
                )
            labels[self._slot[aid]] = value
        info[EXPERT_ACTIONS] = labels

    def render(self) -> Any:
        """The wrapped env's render."""
        return self.env.render()

    def close(self) -> None:
        """Closes the wrapped env."""
        self.env.close()


def _make_team_env(
    env_creator: Callable[[Any], MultiAgentEnv], wrapper_kwargs: dict[str, Any], config: Any
) -> TeamWrapper:
    return TeamWrapper(env_creator(config), **wrapper_kwargs)


def register_team_env(
    name: str, env_creator: Callable[[Any], MultiAgentEnv], **wrapper_kwargs: Any
) -> str:
    """Registers `TeamWrapper(env_creator(env_config), **wrapper_kwargs)` with Tune as `name`.

    Then `ABMapperConfig().environment(name, env_config=...)` trains on it, on every EnvRunner.

    Returns:
        `name`.
    """
    from ray.tune.registry import register_env

    # A partial of a module-level function pickles by reference (plus the user's creator).
    register_env(name, functools.partial(_make_team_env, env_creator, dict(wrapper_kwargs)))
    return name
