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
"""

from __future__ import annotations

import torch
from torch import nn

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
        g = self.grid_fc(self.trunk(grid))
        v = self.vector_fc(vector)
        return self.out(torch.cat([g, v], dim=-1))

    def encode_agents(self, grid: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """All agents at once: `(B, N, C, V, V)`, `(B, N, D)` -> `(B, N, H)`."""
        b, n = grid.shape[:2]
        flat = self(grid.reshape(b * n, *grid.shape[2:]), vector.reshape(b * n, -1))
        return flat.reshape(b, n, -1)
