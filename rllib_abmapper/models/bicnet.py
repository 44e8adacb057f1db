"""BicNet: a bidirectional recurrent net whose sequence axis is the agents of one env step.

Each agent's action depends on every other live agent's features (forward and backward passes
over the sequence), with parameters independent of the number of agents. Finished agents are cut
off the sequence, so they neither receive nor pass messages.

The two directions are two unidirectional nets over the live-first padded sequence, the backward
one reading each row's live prefix reversed. That equals a packed bidirectional net (padding comes
after every live agent in both directions) and trains about 4x faster on CPU than
`pack_padded_sequence`, whose backward pass is the bottleneck at 175 agents.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_abmapper.models.agent_order import sequence_order

COMMUNICATION = ("bigru", "bilstm", "none")


class BicNet(nn.Module):
    """Messages between the agents of each env step.

    Args:
        in_dim: per-agent feature size `H`.
        hidden: recurrent hidden size per direction; the output is `2 * hidden`.
        kind: `"bigru"`, `"bilstm"`, or `"none"` (no communication: a per-agent linear layer of
            the same output size, for ablations and coupling tests).
        order: `"index"` or `"spatial"` (see `agent_order`).
    """

    def __init__(self, in_dim: int, hidden: int, kind: str = "bigru", order: str = "index"):
        super().__init__()
        if kind not in COMMUNICATION:
            raise ValueError(f"communication must be one of {COMMUNICATION}, got {kind!r}")
        self.kind, self.order, self.out_dim = kind, order, 2 * hidden
        if kind == "none":
            self.rnn: nn.Module = nn.Sequential(nn.Linear(in_dim, 2 * hidden), nn.Tanh())
        else:
            cls = nn.GRU if kind == "bigru" else nn.LSTM
            self.rnn = cls(in_dim, hidden, batch_first=True)
            self.rnn_backward = cls(in_dim, hidden, batch_first=True)

    def forward(
        self, features: torch.Tensor, alive: torch.Tensor, positions: torch.Tensor
    ) -> torch.Tensor:
        """`(B, N, H)` features, `(B, N)` bool alive, `(B, N, 2)` cells -> `(B, N, 2*hidden)`.

        Rows of finished agents are zeros.
        """
        if self.kind == "none":
            return self.rnn(features) * alive.unsqueeze(-1)
        b, n, h = features.shape
        perm = sequence_order(self.order, positions, alive)  # (B, N) agent at each slot
        seq = torch.gather(features, 1, perm.unsqueeze(-1).expand(b, n, h))
        # Slot j of row b read backwards: L_b - 1 - j inside the live prefix, itself after it.
        lengths = alive.sum(dim=1, keepdim=True)  # (B, 1)
        slots = torch.arange(n, device=features.device).expand(b, n)
        rev = torch.where(slots < lengths, lengths - 1 - slots, slots)  # (B, N), an involution
        forward_out, _ = self.rnn(seq)  # (B, N, hidden)
        rev_h = rev.unsqueeze(-1).expand(b, n, h)
        backward_out, _ = self.rnn_backward(torch.gather(seq, 1, rev_h))
        hid = backward_out.shape[-1]
        backward_out = torch.gather(backward_out, 1, rev.unsqueeze(-1).expand(b, n, hid))
        out = torch.cat([forward_out, backward_out], dim=-1)  # (B, N, 2*hidden) by slot
        # Back from sequence slots to agent ids.
        result = torch.zeros_like(out).scatter_(
            1, perm.unsqueeze(-1).expand(b, n, out.shape[-1]), out
        )
        return result * alive.unsqueeze(-1)
