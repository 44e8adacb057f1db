"""Policies of the evaluation loop: the protocols, per-episode randomness and the random floor.

A policy maps the state of a `GridWorld` to `(N,)` actions (`Policy`); one that also acts for
several worlds in one call, with randomness drawn per episode, is a `BatchPolicy`. The classical
baseline is `policies.lra_star.LRAStarPolicy` (numpy only), a trained module is
`policies.checkpoint.CheckpointPolicy` (torch); they are not imported here, so that this package
and `lra_star` add no torch import of their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld

__all__ = ["BatchPolicy", "Policy", "RandomPolicy", "episode_generators"]


class Policy(Protocol):
    """Anything that maps the world's current state to `(N,)` actions."""

    def act(self, world: GridWorld) -> np.ndarray:
        """Actions of all agents for the current step."""
        ...


@runtime_checkable
class BatchPolicy(Protocol):
    """A policy that acts for several worlds in one call, with per-episode randomness.

    `evaluate` and `run_episode` use this form when a policy has it (the classical and learned
    policies of this package do), and `act` otherwise.
    """

    def episode_state(self, seed: int) -> Any:
        """What the policy keeps for one episode (its generators, ...), a function of `seed` only."""
        ...

    def act_batch(self, worlds: Sequence[GridWorld], states: Sequence[Any]) -> np.ndarray:
        """`(B, N)` actions for `B` worlds, `states[b]` the episode state of `worlds[b]`."""
        ...


def episode_generators(seed: int, count: int) -> list[np.random.Generator]:
    """`count` independent generators for the policy in the episode whose world seed is `seed`.

    Children of `SeedSequence(seed)`, so they never replay the world's own stream (the root).
    """
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(count)]


class RandomPolicy:
    """Uniformly random actions: the floor."""

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` random actions."""
        return self.rng.integers(0, world.num_actions, world.num_agents)

    def episode_state(self, seed: int) -> np.random.Generator:
        """The episode's generator."""
        return episode_generators(seed, 1)[0]

    def act_batch(
        self, worlds: Sequence[GridWorld], states: Sequence[np.random.Generator]
    ) -> np.ndarray:
        """`(B, N)` random actions, world `b`'s from `states[b]`."""
        return np.stack(
            [
                g.integers(0, w.num_actions, w.num_agents)
                for w, g in zip(worlds, states, strict=True)
            ]
        )
