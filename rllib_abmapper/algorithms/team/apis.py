"""`TeamQCriticAPI`: what the per-agent targets need of a module with a per-agent Q-critic.

`PerAgentTargets` checks for this interface, not for one module class, so every module with a
team Q-critic (AB-Mapper's, MapperAttention's, MapperBicNet's, a user's own) gets its targets.
"""

from __future__ import annotations

import abc

import torch

#: Key of the per-agent Q-values `(B, N, A)` in forward outputs.
Q_VALUES = "q_values"
#: `(B, N, N)` bool batch column: `[b, j, i]`, agent i is among agent j's z nearest (the
#: `neighbours` of `TeamQCriticAPI.q_values`, written by `abmapper.neighbour_masks`).
PA_NEIGHBOURS = "pa_neighbours"


class TeamQCriticAPI(abc.ABC):
    """An RLModule API: per-agent Q-values of a team.

    With `td_targets` the connector also calls RLlib's `TargetNetworkAPI.forward_target(batch)`,
    which must return `{Q_VALUES: (B, N, A)}` from the target critic.
    """

    @abc.abstractmethod
    def q_values(
        self,
        obs: dict[str, torch.Tensor],
        actions: torch.Tensor,
        target: bool = False,
        neighbours: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """`Q_j(o, a)` for every action of every agent.

        Args:
            obs: the team observation, `grid (B, N, C, V, V)`, `vector (B, N, D)`,
                `positions (B, N, 2)`, `alive (B, N)`.
            actions: `(B, N)` the actions taken (the critic sees the others' actions).
            target: use the target critic.
            neighbours: `(B, N, N)` bool, `[b, j, i]`: agent j's critic attends to agent i,
                computed once per batch (the Learner's column `pa_neighbours`, written for
                modules with a `neighbour_masks(obs)` method); None: the module finds them
                itself. A critic that attends to no neighbours ignores it.

        Returns:
            `(B, N, A)` Q-values.
        """
