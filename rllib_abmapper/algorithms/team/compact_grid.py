"""The observation grids of a train batch as uint8, lossless, for the Learner's copies.

A train batch of crowded I holds about 1060 rows x 35 agents x 5 x 15 x 15 float32 grid cells
(160 MB); RLlib shuffles it once per epoch and concatenates a copy of every minibatch, and those
copies cost about a tenth of an iteration (docs/results.md). The `default` observation's cells
are 0, 1 and the trails' `1 - k / (L + 1)` (0.25, 0.5, 0.75 for the default `trail_length` 3),
all multiples of `1 / GRID_SCALE` for every `L + 1` dividing 240. `CompactGrid` stores the grid
as `round(grid * GRID_SCALE)` in uint8 (4x smaller) only where decoding gives back exactly the
same float32 values, and leaves the batch as it is otherwise (other trail lengths, the forecast
channel, a user's own observations); the module decodes with `decode_grid`, so the math is the
same, bit for bit.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.utils.annotations import override

from rllib_abmapper.team_form import GRID

__all__ = ["GRID_SCALE", "CompactGrid", "decode_grid", "encode_grid"]

#: 240 = 2^4 * 3 * 5: trails of every length L with L + 1 dividing it encode exactly.
GRID_SCALE = 240


def decode_grid(grid: torch.Tensor) -> torch.Tensor:
    """A grid as float32: `encode_grid`'s uint8 decoded, any other dtype unchanged.

    Args:
        grid: `(B, N, C, V, V)` float32, or uint8 from `encode_grid`.

    Returns:
        `(B, N, C, V, V)` float32.
    """
    if grid.dtype != torch.uint8:
        return grid
    # A division, not a multiplication by 1/240 (not exact in binary): `encode_grid` checks
    # the round trip with this very function.
    return grid.to(torch.float32) / GRID_SCALE


def encode_grid(grid: torch.Tensor) -> torch.Tensor | None:
    """`grid` as uint8 multiples of `1 / GRID_SCALE`, or None where that is not lossless.

    Args:
        grid: `(..., C, V, V)` float32 grid cells.

    Returns:
        uint8 of the same shape with `decode_grid(result)` equal to `grid` in every element, or
        None (a value outside [0, 1], NaN, or not such a multiple).
    """
    if grid.dtype != torch.float32 or grid.numel() == 0:
        return None
    scaled = grid * GRID_SCALE
    # Out of range (or NaN) first: a cast to uint8 would wrap them and could pass the check.
    if not bool(((scaled >= 0) & (scaled <= GRID_SCALE)).all()):
        return None
    packed = scaled.round_().to(torch.uint8)
    return packed if torch.equal(decode_grid(packed), grid) else None


class CompactGrid(ConnectorV2):
    """Learner connector: every module's `obs[grid]` column as uint8 where `encode_grid` can.

    Placed before the per-agent targets; modules must read the grid through `decode_grid`.
    """

    @override(ConnectorV2)
    def __call__(self, *, rl_module: Any, batch: dict, **kwargs: Any) -> dict:
        for module_batch in batch.values():
            obs = module_batch.get(Columns.OBS)
            if not isinstance(obs, dict) or not isinstance(obs.get(GRID), torch.Tensor):
                continue
            packed = encode_grid(obs[GRID])
            if packed is not None:
                obs[GRID] = packed
        return batch
