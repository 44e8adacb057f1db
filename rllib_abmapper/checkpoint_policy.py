"""A trained team RLModule as a `Policy` of the evaluation loop (no Ray needed).

`abmapper evaluate CHECKPOINT` loads only the RLModule of a checkpoint written by `abmapper train`
(or `algo.save()`; opened by `checkpoints.load_module`), and steps the core world with it, so
learned and classical policies run the same episodes. RLlib checkpoints are pickles: loading one
runs the code it names, so load only checkpoints you or your colleagues wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rllib_abmapper.checkpoints import MODULE_ID, find_module_dir, load_module
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import settle_by_priority
from rllib_abmapper.multi_agent_envs import team_observation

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
        space = self.module.observation_space["grid"]
        self.expected = tuple(space.shape)
        self.vector_size = int(self.module.observation_space["vector"].shape[-1])

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` actions for the world's last observation."""
        grid, vector = world.last_observation
        if tuple(grid.shape) != self.expected:
            raise ConfigError(
                f"checkpoint: the module was trained on observations of shape {self.expected} "
                f"(agents, channels, view, view); this scenario gives {tuple(grid.shape)}"
            )
        if vector.shape[-1] != self.vector_size:
            raise ConfigError(
                f"checkpoint: the module was trained on observation vectors of size "
                f"{self.vector_size}; this scenario gives {vector.shape[-1]} (observe_waiting "
                "adds one entry: --set observe_waiting=true or false, as in training)"
            )
        obs = {
            k: torch.from_numpy(v)[None] for k, v in team_observation(world, grid, vector).items()
        }
        with torch.no_grad():
            logits = self.module.actor_logits(obs)[0]  # (N, A)
        if self.greedy:
            actions = logits.argmax(-1).numpy()
        else:
            probs = torch.softmax(logits, dim=-1)
            actions = torch.multinomial(probs, 1, generator=self.generator)[:, 0].numpy()
        if self.yield_to_priority:
            actions = self._yield(world, actions)
        return actions

    def _yield(self, world: GridWorld, actions: np.ndarray) -> np.ndarray:
        """`actions` with the losers of conflicts between the team's own moves set to stay."""
        pos = world.hist[0]
        target = world.grid_map.neighbours(world.config.connectivity)[pos, actions]
        wants = world.active & (actions != 0) & (target >= 0)
        go = settle_by_priority(pos, target, wants, self.rng.random(pos.size), world.grid_map)
        return np.where(wants & ~go, 0, actions)
