"""Masks moves that the grid world's rules make fail for certain, read off the observation.

A move fails (the agent stays and is penalised) when its target cell is static, off the map, or
held at the previous step by any unit (SPEC section 2; `GridWorld.step`). The `default`
observation shows all of these in the 3 x 3 centre of the window: channel 0 marks static cells,
off-map cells and finished agents; channels 1 and 2 mark other agents and dynamic obstacles with
1.0 where they stand now (older trail cells are fainter). Such moves are pure losses, so giving
them zero probability removes collisions without removing any choice that could succeed. Moves
into cells that are free now but contested by another unit's move are left alone: whether they
fail depends on the others' actions.
"""

from __future__ import annotations

from typing import Annotated, Any

import torch
from pydantic import BeforeValidator, Field
from torch import nn

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_map import action_deltas
from rllib_abmapper.env.observations import (
    AGENT_CHANNEL,
    DEFAULT_NUM_CHANNELS,
    OBSTACLE_CHANNEL,
    STATIC_CHANNEL,
)

#: Allowed values of `mask_blocked_moves`.
MASK_MODES = ("none", "static", "occupied")


def _bool_means_static(value: Any) -> Any:
    # YAMLs and checkpoints written when the option was a bool keep loading.
    return ("static" if value else "none") if isinstance(value, bool) else value


#: The pydantic type of a `model_config.mask_blocked_moves` field: a mode, `true` = `static`.
MaskMode = Annotated[
    str, BeforeValidator(_bool_means_static), Field(pattern=f"^({'|'.join(MASK_MODES)})$")
]
#: Channels of the `default` observation (`env.observations`), the only one the mask reads.
DEFAULT_CHANNELS = DEFAULT_NUM_CHANNELS
#: Logit of a masked move: large and finite, so probabilities are 0 while entropy and log-ratios
#: stay finite.
BLOCKED_LOGIT = -1e9
# Trail cells fade to at most 1 - 1 / (L + 1) <= 0.75 (L >= 1 gives 0.5): above this is "now".
_NOW = 0.99


class BlockedMoveMask(nn.Module):
    """Sets the logits of moves into blocked cells to `BLOCKED_LOGIT`; staying is never masked.

    Args:
        mode: `static` (channel 0 only) or `occupied` (also cells another agent or a dynamic
            obstacle stands on now).
        deltas: `(A, 2)` (row, col) offsets of the actions, action 0 staying.
        view: window side `V`.
    """

    def __init__(self, mode: str, deltas: torch.Tensor, view: int):
        super().__init__()
        if mode not in MASK_MODES[1:]:
            raise ValueError(f"mode must be one of {MASK_MODES[1:]}, got {mode!r}")
        self.mode = mode
        r = view // 2
        # Flat index, in the (V, V) window, of the cell each action moves to.
        self.register_buffer(
            "target_cells", (r + deltas[:, 0]) * view + (r + deltas[:, 1]), persistent=False
        )

    def blocked(self, grid: torch.Tensor) -> torch.Tensor:
        """`(B, N, A)` bool: the move is certain to fail. `grid` is `(B, N, C, V, V)`."""
        cells = grid.flatten(3)[..., self.target_cells]  # (B, N, C, A)
        blocked = cells[:, :, STATIC_CHANNEL] > 0.5
        if self.mode == "occupied":
            # Agents and dynamic obstacles: two adjacent channels, one slice.
            moving = cells[:, :, AGENT_CHANNEL : OBSTACLE_CHANNEL + 1]
            blocked = blocked | (moving > _NOW).any(dim=2)
        blocked[..., 0] = False  # staying is always possible
        return blocked

    def forward(self, logits: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        """`(B, N, A)` logits with blocked moves masked."""
        return logits.masked_fill(self.blocked(grid), BLOCKED_LOGIT)


def build_move_mask(
    mode: str, num_channels: int, view: int, num_actions: int
) -> BlockedMoveMask | None:
    """The mask a module's `model_config.mask_blocked_moves` asks for (None for `none`).

    Raises:
        ConfigError: the observation is not the `default` encoding the mask reads (5 channels,
            6 with the forecast channel appended).
    """
    if mode == "none":
        return None
    if num_channels not in (DEFAULT_CHANNELS, DEFAULT_CHANNELS + 1):
        raise ConfigError(
            f"model_config.mask_blocked_moves needs the 'default' observation ({DEFAULT_CHANNELS} "
            f"channels, channel {STATIC_CHANNEL} static), got {num_channels} channels"
        )
    deltas = torch.as_tensor(action_deltas(4 if num_actions == 5 else 8))
    return BlockedMoveMask(mode, deltas, view)


def mask_moves(
    mask: BlockedMoveMask | None, logits: torch.Tensor, grid: torch.Tensor
) -> torch.Tensor:
    """`logits` `(B, N, A)` with `mask` applied, or unchanged when there is no mask."""
    return logits if mask is None else mask(logits, grid)
