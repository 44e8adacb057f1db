"""An actor exported by `abmapper export` (`.onnx` or `.pt`) as a policy of the evaluation loop.

The same acting as `policies.checkpoint.CheckpointPolicy` (greedy or sampled, per-episode
randomness, a shield) from the file's logits, without Ray; an `.onnx` file needs no torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.exported_actor import ExportedActor
from rllib_abmapper.policies import episode_generators
from rllib_abmapper.policies.logit_actions import decide
from rllib_abmapper.policies.shielding import check_shield
from rllib_abmapper.team_form import ALIVE, team_observation

__all__ = ["ExportedPolicy"]


class ExportedPolicy:
    """Acts with an exported actor file.

    Args:
        path: a file written by `abmapper export`.
        greedy: each agent's most likely action (True) or sampled ones (False).
        seed: seed of `act`'s generators (`evaluate` draws per episode instead).
        shield: `"none"`, `"yield"` or `"pibt"` (`policies.shielding`).

    Raises:
        ConfigError: the file is missing or not an exported actor, or `shield` is unknown.
    """

    def __init__(self, path: str | Path, greedy: bool = False, seed: int = 0, shield: str = "none"):
        self.path = Path(path)
        self.shield = check_shield(shield)
        self.greedy = greedy
        self.actor = ExportedActor(self.path)
        self.generators = episode_generators(seed, 2)

    def check(self, world: GridWorld) -> None:
        """Raises `ConfigError` when the world's observations do not fit the actor."""
        self._logits([world])

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` actions for the world's last observation (the policy's own generators)."""
        return self.act_batch([world], [self.generators])[0]

    def episode_state(self, seed: int) -> list[np.random.Generator]:
        """The episode's generators of sampled actions and of the shield's priorities."""
        return episode_generators(seed, 2)

    def act_batch(
        self, worlds: Sequence[GridWorld], states: Sequence[list[np.random.Generator]]
    ) -> np.ndarray:
        """`(B, N)` actions for `B` worlds from one call of the actor, world `b` from `states[b]`."""
        n = worlds[0].num_agents
        uniforms = None if self.greedy else np.stack([s[0].random(n) for s in states])
        priorities = None
        if self.shield != "none":
            priorities = np.stack([s[1].random(n) for s in states])
        return decide(worlds, self._logits, uniforms, priorities, self.shield)

    def _logits(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        """`(B, N, A)` logits of the worlds' last observations, `(B, N)` bool alive."""
        obs = [team_observation(w, *w.last_observation) for w in worlds]
        batch = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
        logits, _ = self.actor(batch)
        return np.asarray(logits), batch[ALIVE] > 0.5

    def __getstate__(self) -> dict[str, Any]:
        # A worker process of `evaluate` opens the file again (sessions do not pickle).
        return {k: v for k, v in self.__dict__.items() if k != "actor"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.actor = ExportedActor(self.path)
