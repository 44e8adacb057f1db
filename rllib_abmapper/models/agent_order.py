"""Orders of the agents along BicNet's sequence axis.

`index` keeps the agents' ids (the paper). `spatial` sorts them along a Hilbert curve over the
map, so agents next to each other in the sequence are, mostly, next to each other on the map and
the recurrent net's short memory spans real neighbours. Finished agents go last either way (they
are then cut off the sequence).
"""

from __future__ import annotations

import torch

AGENT_ORDERS = ("index", "spatial")


def hilbert_index(rows: torch.Tensor, cols: torch.Tensor, bits: int = 10) -> torch.Tensor:
    """Position of integer cells along a Hilbert curve of side `2**bits` (batched, any shape)."""
    x = cols.long().clone()
    y = rows.long().clone()
    d = torch.zeros_like(x)
    side = 1 << bits
    s = side >> 1
    while s > 0:
        rx = ((x & s) > 0).long()
        ry = ((y & s) > 0).long()
        d += s * s * ((3 * rx) ^ ry)
        # Rotate the quadrant so the curve stays continuous.
        flip = (ry == 0) & (rx == 1)
        x = torch.where(flip, side - 1 - x, x)
        y = torch.where(flip, side - 1 - y, y)
        swap = ry == 0
        x, y = torch.where(swap, y, x), torch.where(swap, x, y)
        s >>= 1
    return d


def sequence_order(order: str, positions: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """`(B, N)` permutation: the agent at each sequence slot, live agents first.

    Args:
        order: `"index"` or `"spatial"`.
        positions: `(B, N, 2)` (row, col) cells.
        alive: `(B, N)` bool, agents still acting.
    """
    n = alive.shape[-1]
    if order == "index":
        key = torch.arange(n, device=alive.device).expand_as(alive)
    elif order == "spatial":
        key = hilbert_index(positions[..., 0], positions[..., 1])
        key = key * n + torch.arange(n, device=alive.device)  # ties by id: a strict order
    else:
        raise ValueError(f"agent_order must be one of {AGENT_ORDERS}, got {order!r}")
    big = key.max() + 1 if key.numel() else 1
    return torch.argsort(torch.where(alive, key, key + big), dim=-1)
