"""One batched categorical over all agents of a team: `(B, N * A)` logits -> `(B, N)` actions.

RLlib's `TorchMultiCategorical` builds one distribution per agent in a Python loop, which halves
sampling speed at 35 agents (rllib-2.60 notes, gotcha 9). `logp`, `entropy` and `kl` are summed
over agents so RLlib sees one number per env step; the learner recomputes per-agent terms itself.
"""

from __future__ import annotations

import functools
from typing import Any

import torch
from ray.rllib.core.distribution.torch.torch_distribution import (
    TorchCategorical,
    TorchDeterministic,
)

__all__ = ["TeamCategoricalModule", "team_categorical"]


@functools.cache
def team_categorical(num_actions: int) -> type[TorchCategorical]:
    """The `TeamCategorical` class for `num_actions` actions per agent (one class per size)."""

    class TeamCategorical(TorchCategorical):
        """Categorical over `(..., N, A)`; RLlib passes and stores the flat `(..., N * A)`."""

        actions_per_agent = num_actions

        def __init__(self, logits: torch.Tensor | None = None, probs: Any = None, **kwargs: Any):
            del probs, kwargs
            super().__init__(logits=logits.reshape(*logits.shape[:-1], -1, num_actions))

        def logp(self, value: torch.Tensor, **kwargs: Any) -> torch.Tensor:
            return self._dist.log_prob(value.long()).sum(-1)

        def entropy(self) -> torch.Tensor:
            return self._dist.entropy().sum(-1)

        def kl(self, other: TorchCategorical) -> torch.Tensor:
            return torch.distributions.kl.kl_divergence(self._dist, other._dist).sum(-1)

        def to_deterministic(self) -> TorchDeterministic:
            return TorchDeterministic(loc=torch.argmax(self._dist.logits, dim=-1))

        @classmethod
        def from_logits(cls, logits: torch.Tensor, **kwargs: Any) -> TeamCategorical:
            return cls(logits=logits)

    return TeamCategorical


class TeamCategoricalModule:
    """RLModule mixin: one team categorical for inference, exploration and training.

    The module sets `_dist_cls` (a `team_categorical` class) in its `setup`.
    """

    _dist_cls: type

    def get_inference_action_dist_cls(self) -> type:
        """The module's `_dist_cls`."""
        return self._dist_cls

    def get_exploration_action_dist_cls(self) -> type:
        """The module's `_dist_cls`."""
        return self._dist_cls

    def get_train_action_dist_cls(self) -> type:
        """The module's `_dist_cls`."""
        return self._dist_cls
