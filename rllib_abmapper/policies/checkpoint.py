"""A trained team RLModule as a `Policy` of the evaluation loop (no Ray needed).

`abmapper evaluate CHECKPOINT` loads only the RLModule of a checkpoint written by `abmapper train`
(or `algo.save()`; opened by `checkpoints.load_module`), and steps the core world with it, so
learned and classical policies run the same episodes. RLlib checkpoints are pickles: loading one
runs the code it names, so load only checkpoints you or your colleagues wrote.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rllib_abmapper.checkpoints import MODULE_ID, find_module_dir, load_module
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import yield_moves
from rllib_abmapper.policies import episode_generators
from rllib_abmapper.team_form import GRID, VECTOR, team_observation

__all__ = ["MODULE_ID", "CheckpointPolicy", "find_module_dir"]


class CheckpointPolicy:
    """Acts with the actor of a trained ABMapper module.

    Args:
        path: a checkpoint, trial or experiment folder.
        greedy: take each agent's most likely action (True) or sample from the policy (False).
        seed: seed of the sampling generator (and of the yielding priorities).
        yield_to_priority: after choosing, agents whose moves would conflict with each other
            (same cell, crossing diagonals) let a random priority decide, the others stay: the
            one-step yielding `LRAStarPolicy` applies to itself, so both can be compared under
            the paper's rules on equal terms. Off by default (the paper's actor alone).
    """

    def __init__(
        self,
        path: str | Path,
        greedy: bool = False,
        seed: int = 0,
        yield_to_priority: bool = False,
    ):
        torch.set_num_threads(1)
        self.module, self.module_dir = load_module(path)
        self.greedy = greedy
        self.generator = torch.Generator().manual_seed(seed)
        self.yield_to_priority = yield_to_priority
        self.rng = np.random.default_rng(seed)
        space = self.module.observation_space[GRID]
        # The team size is the world's (any N >= 1) unless the module has per-agent weights.
        self.trained_agents = int(space.shape[0])
        self.any_team_size = bool(getattr(self.module, "any_team_size", False))
        self.expected = tuple(space.shape[1:])  # (channels, view, view) of one agent
        self.vector_size = int(self.module.observation_space[VECTOR].shape[-1])

    def check(self, world: GridWorld) -> None:
        """Raises `ConfigError` when the world's observations do not fit the module.

        Channels, view and vector size must be the training's; the number of agents may differ
        (the module acts for any team size), except for a module with one network per agent.
        """
        grid, vector = world.last_observation
        if tuple(grid.shape[1:]) != self.expected:
            raise ConfigError(
                f"checkpoint: the module was trained on observations of shape {self.expected} "
                f"per agent (channels, view, view); this scenario gives {tuple(grid.shape[1:])} "
                "(obs_radius and observation must be as in training)"
            )
        if not self.any_team_size and world.num_agents != self.trained_agents:
            raise ConfigError(
                f"checkpoint: this {type(self.module).__name__} has one network per agent, "
                f"trained with {self.trained_agents} agents; this scenario has "
                f"{world.num_agents} (--set num_agents={self.trained_agents}; AB-Mapper and "
                "MapperBicNet modules run at any team size)"
            )
        if vector.shape[-1] != self.vector_size:
            raise ConfigError(
                f"checkpoint: the module was trained on observation vectors of size "
                f"{self.vector_size}; this scenario gives {vector.shape[-1]} (observe_waiting "
                "adds one entry: --set observe_waiting=true or false, as in training)"
            )

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` actions for the world's last observation (the policy's own generators)."""
        n = world.num_agents
        uniforms = None
        if not self.greedy:
            uniforms = torch.rand(n, generator=self.generator, dtype=torch.float64).numpy()[None]
        priorities = self.rng.random((1, n)) if self.yield_to_priority else None
        return self._choose([world], uniforms, priorities)[0]

    def episode_state(self, seed: int) -> list[np.random.Generator]:
        """The episode's generators of sampled actions and of yielding priorities."""
        return episode_generators(seed, 2)

    def act_batch(
        self, worlds: Sequence[GridWorld], states: Sequence[list[np.random.Generator]]
    ) -> np.ndarray:
        """`(B, N)` actions for `B` worlds from one forward of the module.

        World `b` draws from `states[b]` only, and its actions are those of a forward of its
        observation alone (see `choose_actions`), so they do not depend on the other worlds.
        """
        n = worlds[0].num_agents
        uniforms = None if self.greedy else np.stack([s[0].random(n) for s in states])
        priorities = np.stack([s[1].random(n) for s in states]) if self.yield_to_priority else None
        return self._choose(worlds, uniforms, priorities)

    def _logits(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        """`(B, N, A)` float32 logits of the worlds' last observations, `(B, N)` bool alive."""
        obs = [team_observation(w, *w.last_observation) for w in worlds]
        # The worlds' grids are channels-last in memory; an MLP encoder flattens `(C, V, V)`
        # rows, so the batch is laid out that way here, where numpy's copy is 2-3x faster than
        # the strided copy torch's flatten would make (measured on crowded III).
        # (Mapper's modules have no `actor_encoder`: any layout gives the same values.)
        encoder = getattr(self.module, "actor_encoder", None)
        channels_last = bool(getattr(encoder, "channels_last", False))
        batch = {k: torch.from_numpy(_stack([o[k] for o in obs], channels_last)) for k in obs[0]}
        with torch.no_grad():
            logits = self.module.actor_logits(batch).numpy()
        return logits, batch["alive"].numpy() > 0.5

    def _choose(
        self,
        worlds: Sequence[GridWorld],
        uniforms: np.ndarray | None,
        priorities: np.ndarray | None,
    ) -> np.ndarray:
        """`(B, N)` actions: greedy (`uniforms` None) or sampled by `(B, N)` uniforms."""
        self.check(worlds[0])  # the worlds of one call share one config
        logits, alive = self._logits(worlds)
        actions, unsure = choose_actions(logits, uniforms, alive)
        if len(worlds) > 1:
            # A decision this close to flipping is made again from the world's own forward,
            # the one-world computation, so batching never changes an action.
            for b in np.flatnonzero(unsure):
                one, _ = self._logits([worlds[b]])
                u = None if uniforms is None else uniforms[b : b + 1]
                actions[b] = choose_actions(one, u, alive[b : b + 1])[0][0]
        if priorities is not None:
            for b, world in enumerate(worlds):
                actions[b] = self._yield(world, actions[b], priorities[b])
        return actions

    def _yield(self, world: GridWorld, actions: np.ndarray, priorities: np.ndarray) -> np.ndarray:
        """`actions` with the losers of conflicts between the team's own moves set to stay."""
        return yield_moves(
            world.cells, actions, world.neighbours, priorities, world.grid_map, world.active
        )

    def __getstate__(self) -> dict[str, Any]:
        # A copy (a worker process of `evaluate`) loads the module again from its folder.
        state = {k: v for k, v in self.__dict__.items() if k not in ("module", "generator")}
        state["generator_state"] = self.generator.get_state().numpy()  # not via shared memory
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        torch.set_num_threads(1)
        generator_state = state.pop("generator_state")
        self.__dict__.update(state)
        # The same checks and warning filter as in the parent process.
        self.module, _ = load_module(self.module_dir)
        self.generator = torch.Generator()
        self.generator.set_state(torch.from_numpy(generator_state))


def _stack(arrays: list[np.ndarray], keep_layout: bool) -> np.ndarray:
    """`arrays` stacked on a new leading axis, in their memory layout or C-contiguous."""
    if keep_layout:
        return np.stack(arrays)
    out = np.empty((len(arrays), *arrays[0].shape), dtype=arrays[0].dtype)
    return np.stack(arrays, out=out)


#: Relative margin under which a decision made from a batched forward is made again from the
#: world's own forward. Batched and one-world forwards of the same observation differ by float
#: rounding (measured: at most 6e-8 on logits of magnitude about 1, crowded I and III, B = 1 vs
#: 16); a decision can only differ where its margin is below twice that.
DECISION_MARGIN = 4e-6


def choose_actions(
    logits: np.ndarray, uniforms: np.ndarray | None, alive: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy or inverse-CDF sampled actions, and the worlds where a decision was close.

    Args:
        logits: `(B, N, A)` float32 logits (blocked moves at -1e9 get probability 0).
        uniforms: `(B, N)` uniforms in [0, 1) for sampling, or None for greedy actions.
        alive: `(B, N)` bool, agents whose actions matter.

    Returns:
        `(B, N)` int64 actions, and `(B,)` bool: some live agent's decision is within
        `DECISION_MARGIN` (scaled by the largest logit) of another action.
    """
    z = logits.astype(np.float64)
    tol = DECISION_MARGIN * (1.0 + np.abs(np.where(z > -1e8, z, 0.0)).max(-1))  # (B, N)
    if uniforms is None:
        actions = z.argmax(-1)
        top = np.take_along_axis(z, actions[..., None], -1)[..., 0]
        np.put_along_axis(z, actions[..., None], -np.inf, -1)
        close = top - z.max(-1) < tol
    else:
        p = np.exp(z - z.max(-1, keepdims=True))
        c = np.cumsum(p, -1)
        c /= c[..., -1:]
        # The first action whose cumulative probability passes u; zero-probability (masked)
        # actions never are, as their cumulative value equals the one before.
        actions = (c <= uniforms[..., None]).sum(-1)
        close = (np.abs(c[..., :-1] - uniforms[..., None]) < tol[..., None]).any(-1)
    return actions.astype(np.int64), (close & alive).any(-1)
