"""Per-agent observation encoders: `(B*, C, V, V)` windows + `(B*, D)` vectors -> `(B*, H)`.

Three variants, all shared across agents:

* `paper`: the reference code's 6-layer CNN (conv3x3 32-32-32, max-pool 3/3, conv3x3 64-64-32,
  max-pool 3/2, flatten -> fc 64; vector -> fc 64; concat -> fc), with the ReLUs it lacks. About
  12 MFLOP per agent-step at 15 x 15: faithful, and slow on CPU.
* `light`: three stride-2 3x3 convolutions (16-32-32 channels) -> fc; the same vector branch.
  About 40x cheaper; the default where it learns as well (README, "Results").
* `mlp`: the flattened window -> fc 128 -> fc; the same vector branch. No spatial prior, but on
  CPU a matrix product beats a small convolution: about 4x the training throughput of `light`.

Convolutions run in channels-last memory layout, about 1.6x faster on CPU for these sizes.

`encode_agents_pair` runs two `mlp` encoders of the same input (AB-Mapper's actor and critic
in the Learner) with their first layers as one product: both weights stacked, one pass over the
window instead of two (the same dot products; about 1.1x on that layer, docs/results.md).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

ENCODERS = ("light", "paper", "mlp")


def _conv_trunk(kind: str, channels: int, view: int) -> nn.Sequential:
    if kind == "paper":
        return nn.Sequential(
            nn.Conv2d(channels, 32, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(3, stride=3),
            nn.Conv2d(32, 64, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(64, 32, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(3, stride=2),
            nn.Flatten(),
        )
    if kind == "light":
        return nn.Sequential(
            nn.Conv2d(channels, 16, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
    if kind == "mlp":
        return nn.Sequential(nn.Flatten(), nn.Linear(channels * view * view, 128), nn.ReLU())
    raise ValueError(f"encoder must be one of {ENCODERS}, got {kind!r}")


class ObservationEncoder(nn.Module):
    """Encodes one agent's window and vector into a feature vector.

    Args:
        kind: `"light"`, `"paper"` or `"mlp"` (module docstring).
        channels: window channels `C`.
        view: window side `V`.
        vector_dim: vector size `D`.
        hidden: output size `H` (64 in the paper).
    """

    def __init__(self, kind: str, channels: int, view: int, vector_dim: int, hidden: int):
        super().__init__()
        self.trunk = _conv_trunk(kind, channels, view)
        self.channels_last = kind != "mlp"
        if self.channels_last:
            self.trunk.to(memory_format=torch.channels_last)
        with torch.no_grad():
            flat = self.trunk(torch.zeros(1, channels, view, view)).shape[-1]
        self.grid_fc = nn.Sequential(nn.Linear(flat, hidden), nn.ReLU())
        self.vector_fc = nn.Sequential(nn.Linear(vector_dim, hidden), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())
        self.hidden = hidden

    def forward(self, grid: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """`grid` `(B*, C, V, V)`, `vector` `(B*, D)` -> `(B*, H)`."""
        if self.channels_last:
            grid = grid.contiguous(memory_format=torch.channels_last)
        return self.head(self.trunk(grid), vector)

    def head(self, trunk_out: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """The layers after the trunk: `(B*, F)` trunk output, `(B*, D)` vector -> `(B*, H)`."""
        g = self.grid_fc(trunk_out)
        v = self.vector_fc(vector)
        return self.out(torch.cat([g, v], dim=-1))

    def encode_agents(self, grid: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """All agents at once: `(B, N, C, V, V)`, `(B, N, D)` -> `(B, N, H)`."""
        b, n = grid.shape[:2]
        flat = self(grid.reshape(b * n, *grid.shape[2:]), vector.reshape(b * n, -1))
        return flat.reshape(b, n, -1)


def encode_agents_pair(
    first: ObservationEncoder,
    second: ObservationEncoder,
    grid: torch.Tensor,
    vector: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`first.encode_agents(...)` and `second.encode_agents(...)` of the same input, `(B, N, H)`.

    Two `mlp` encoders share their first product: `flat @ [W1; W2]^T` once, split by columns
    (the same dot products, so the same values up to float rounding; gradients reach each
    encoder's own weights). Other kinds run one after the other.

    Args:
        first: an encoder.
        second: another encoder of the same window and vector sizes.
        grid: `(B, N, C, V, V)` windows.
        vector: `(B, N, D)` vectors.
    """
    if first.channels_last or second.channels_last:
        return first.encode_agents(grid, vector), second.encode_agents(grid, vector)
    b, n = grid.shape[:2]
    flat, vec = grid.reshape(b * n, -1), vector.reshape(b * n, -1)
    layer_a, layer_b = first.trunk[1], second.trunk[1]  # Flatten, Linear, ReLU
    both = F.linear(
        flat,
        torch.cat([layer_a.weight, layer_b.weight]),
        torch.cat([layer_a.bias, layer_b.bias]),
    ).relu()
    trunk_a, trunk_b = both.split([layer_a.out_features, layer_b.out_features], dim=-1)
    return (
        first.head(trunk_a, vec).reshape(b, n, -1),
        second.head(trunk_b, vec).reshape(b, n, -1),
    )
