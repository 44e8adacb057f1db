"""A learner connector that computes the critic's nearest-z masks once per train batch.

The attention critic attends, for each agent, to its z nearest live others: a `(B, N, N)` mask
that depends on the observation alone (`models.attention_critic.neighbour_mask`). The Learner
takes `num_epochs` passes over the same rows, so the mask is computed here, once per row, and
travels with each minibatch as the column `pa_neighbours`; every gradient step reads it instead of
redoing `cdist` and `top-k` (about 1.7 s of an iteration at 175 agents, docs/results.md). The same
masks, so the same losses and gradients.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.utils.annotations import override

from rllib_abmapper.algorithms.team.apis import PA_NEIGHBOURS

__all__ = ["PA_NEIGHBOURS", "NeighbourMasks"]


class NeighbourMasks(ConnectorV2):
    """Writes `pa_neighbours` for every module with a `neighbour_masks(obs)` method."""

    @override(ConnectorV2)
    def __call__(self, *, rl_module: Any, batch: dict, **kwargs: Any) -> dict:
        for module_id, module_batch in batch.items():
            masks_of = getattr(rl_module[module_id].unwrapped(), "neighbour_masks", None)
            if masks_of is None:
                continue
            with torch.no_grad():
                masks = masks_of(module_batch[Columns.OBS])
            if masks is not None:
                module_batch[PA_NEIGHBOURS] = masks
        return batch
