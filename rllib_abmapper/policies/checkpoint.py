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
from rllib_abmapper.policies import episode_generators
from rllib_abmapper.policies.actor_pass import ActorPass
from rllib_abmapper.policies.logit_actions import DECISION_MARGIN, choose_actions, decide
from rllib_abmapper.policies.precision import check_precision
from rllib_abmapper.policies.shielding import check_shield
from rllib_abmapper.team_form import GRID, VECTOR

__all__ = ["DECISION_MARGIN", "MODULE_ID", "CheckpointPolicy", "choose_actions", "find_module_dir"]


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
        shield: `"none"`, `"yield"` or `"pibt"` (`policies.shielding`); when given it replaces
            `yield_to_priority`. PIBT takes each agent's chosen action first, then the others
            by probability.
        precision: `"fp32"` (default: the module's actions) or `"bf16"` (the encoder's first
            layer in bfloat16, faster on CPUs with AMX; actions differ from fp32's:
            `policies.actor_pass`).

    Raises:
        ConfigError: `precision` or `shield` is not an allowed value.
    """

    def __init__(
        self,
        path: str | Path,
        greedy: bool = False,
        seed: int = 0,
        yield_to_priority: bool = False,
        shield: str | None = None,
        precision: str = "fp32",
    ):
        torch.set_num_threads(1)
        self.precision = check_precision(precision)
        self.module, self.module_dir = load_module(path)
        self.actor = ActorPass(self.module, self.precision)
        self.greedy = greedy
        self.generator = torch.Generator().manual_seed(seed)
        self.shield = check_shield(shield or ("yield" if yield_to_priority else "none"))
        self.rng = np.random.default_rng(seed)
        space = self.module.observation_space[GRID]
        # The team size is the world's (any N >= 1) unless the module has per-agent weights.
        self.trained_agents = int(space.shape[0])
        self.any_team_size = bool(getattr(self.module, "any_team_size", False))
        self.expected = tuple(space.shape[1:])  # (channels, view, view) of one agent
        self.vector_size = int(self.module.observation_space[VECTOR].shape[-1])

    @property
    def observes_finished(self) -> bool:
        """Whether the policy reads finished agents' observation rows (`evaluation`).

        An AB-Mapper actor does not (no live agent's logit depends on them: BicNet cuts
        finished agents off its sequences), so evaluation leaves them unbuilt; Mapper's
        modules are not checked for it and get every row.
        """
        return not self.actor.lean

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
        priorities = self.rng.random((1, n)) if self.shield != "none" else None
        return self._choose([world], uniforms, priorities)[0]

    def episode_state(self, seed: int) -> list[np.random.Generator]:
        """The episode's generators of sampled actions and of the shield's priorities."""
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
        priorities = np.stack([s[1].random(n) for s in states]) if self.shield != "none" else None
        return self._choose(worlds, uniforms, priorities)

    def _logits(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        """`(B, N, A)` float32 logits of the worlds' last observations, `(B, N)` bool alive."""
        return self.actor(worlds)

    def _choose(
        self,
        worlds: Sequence[GridWorld],
        uniforms: np.ndarray | None,
        priorities: np.ndarray | None,
    ) -> np.ndarray:
        """`(B, N)` actions: greedy (`uniforms` None) or sampled by `(B, N)` uniforms."""
        self.check(worlds[0])  # the worlds of one call share one config
        # The lean pass rounds differently from the module: its close calls are made again
        # from the module's own forward of the world (float32 only; bf16 is its own numbers).
        exact = self.actor.reference if self.actor.lean and self.precision == "fp32" else None
        return decide(worlds, self._logits, uniforms, priorities, self.shield, exact)

    def __getstate__(self) -> dict[str, Any]:
        # A copy (a worker process of `evaluate`) loads the module again from its folder.
        skip = ("module", "generator", "actor")
        state = {k: v for k, v in self.__dict__.items() if k not in skip}
        state["generator_state"] = self.generator.get_state().numpy()  # not via shared memory
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        torch.set_num_threads(1)
        generator_state = state.pop("generator_state")
        self.__dict__.update(state)
        # The same checks and warning filter as in the parent process.
        self.module, _ = load_module(self.module_dir)
        self.actor = ActorPass(self.module, self.precision)
        self.generator = torch.Generator()
        self.generator.set_state(torch.from_numpy(generator_state))
