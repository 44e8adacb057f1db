"""The centralized critic: each agent attends to the state-action encodings of its z nearest.

For agent j: `Q_j(o, a) = f(h(o_j), x_j)` with `x_j = sum_i alpha_i v_i` over the `z` live agents
`i != j` nearest to j by Euclidean distance, `e_i = g(o_i, a_i)` a one-layer state-action
encoding, keys/values from `e_i`, the query from `h(o_j)`, and
`alpha = softmax(q k^T / sqrt(d_k))` per head (SPEC section 1, MAAC-style). It outputs Q for all of
j's own actions in one pass. Agents outside the z nearest are never gathered, so they have exactly
zero influence on `Q_j`.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def nearest_neighbours(
    positions: torch.Tensor, alive: torch.Tensor, z: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The z nearest live other agents of every agent, batched with `topk`.

    Args:
        positions: `(B, N, 2)` cells.
        alive: `(B, N)` bool.
        z: neighbours per agent (at most N - 1 are returned).

    Returns:
        `(index, valid)`: `(B, N, k)` int64 neighbour ids and bool validity (False where fewer
        than k live others exist), `k = min(z, N - 1)`.
    """
    n = positions.shape[1]
    k = max(0, min(z, n - 1))
    dist = torch.cdist(positions.float(), positions.float())  # (B, N, N)
    blocked = ~alive.unsqueeze(1) | torch.eye(n, dtype=torch.bool, device=alive.device)
    dist = dist.masked_fill(blocked, math.inf)
    values, index = torch.topk(dist, k, dim=-1, largest=False)
    return index, torch.isfinite(values)


class NearestAttentionCritic(nn.Module):
    """Q-values of every agent's actions from its own encoding and its z nearest neighbours.

    Args:
        feature_dim: size of the per-agent state encodings `h(o)` fed in.
        num_actions: `A`.
        z: neighbours attended to.
        heads: attention heads.
        attention_dim: total key/query/value size (split over heads).
    """

    def __init__(self, feature_dim: int, num_actions: int, z: int, heads: int, attention_dim: int):
        super().__init__()
        if attention_dim % heads:
            raise ValueError(f"attention_dim {attention_dim} must divide by heads {heads}")
        self.z, self.heads, self.num_actions = z, heads, num_actions
        self.head_dim = attention_dim // heads
        self.state_action = nn.Sequential(
            nn.Linear(feature_dim + num_actions, attention_dim), nn.LeakyReLU()
        )
        self.query = nn.Linear(feature_dim, attention_dim, bias=False)
        self.key = nn.Linear(attention_dim, attention_dim, bias=False)
        self.value = nn.Sequential(nn.Linear(attention_dim, attention_dim), nn.LeakyReLU())
        self.q_head = nn.Sequential(
            nn.Linear(feature_dim + attention_dim, feature_dim),
            nn.LeakyReLU(),
            nn.Linear(feature_dim, num_actions),
        )

    def forward(
        self,
        features: torch.Tensor,
        actions: torch.Tensor,
        positions: torch.Tensor,
        alive: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q-values `(B, N, A)` and the attention weights `(B, N, heads, k)`.

        Args:
            features: `(B, N, F)` state encodings `h(o_i)`.
            actions: `(B, N)` int actions taken (the neighbours' enter `e_i`).
            positions: `(B, N, 2)` cells, for the nearest-neighbour choice.
            alive: `(B, N)` bool; finished agents are nobody's neighbours.
        """
        b, n, _ = features.shape
        index, valid = nearest_neighbours(positions, alive, self.z)  # (B, N, k)
        k = index.shape[-1]
        onehot = F.one_hot(actions.long(), self.num_actions).to(features.dtype)
        e = self.state_action(torch.cat([features, onehot], dim=-1))  # (B, N, D)
        d = e.shape[-1]
        # Gather the neighbours' encodings: (B, N, k, D).
        flat = index.reshape(b, n * k, 1).expand(b, n * k, d)
        e_nb = torch.gather(e, 1, flat).reshape(b, n, k, d)
        q = self.query(features).reshape(b, n, 1, self.heads, self.head_dim)
        keys = self.key(e_nb).reshape(b, n, k, self.heads, self.head_dim)
        vals = self.value(e_nb).reshape(b, n, k, self.heads, self.head_dim)
        scores = (q * keys).sum(-1) / math.sqrt(self.head_dim)  # (B, N, k, heads)
        scores = scores.masked_fill(~valid.unsqueeze(-1), -math.inf)
        alpha = torch.softmax(scores, dim=2)
        # An agent with no live neighbour attends to nothing: zero context, not NaN.
        alpha = torch.nan_to_num(alpha, nan=0.0) * valid.unsqueeze(-1)
        context = (alpha.unsqueeze(-1) * vals).sum(dim=2).reshape(b, n, d)  # (B, N, D)
        q_values = self.q_head(torch.cat([features, context], dim=-1))
        return q_values, alpha.permute(0, 1, 3, 2)


class IndependentCritic(nn.Module):
    """A critic without attention: Q-values from the agent's own encoding only (ablations)."""

    def __init__(self, feature_dim: int, num_actions: int):
        super().__init__()
        self.q_head = nn.Sequential(
            nn.Linear(feature_dim, feature_dim), nn.LeakyReLU(), nn.Linear(feature_dim, num_actions)
        )

    def forward(
        self,
        features: torch.Tensor,
        actions: torch.Tensor,
        positions: torch.Tensor,
        alive: torch.Tensor,
    ) -> tuple[torch.Tensor, None]:
        """Q-values `(B, N, A)` (the other arguments are unused)."""
        del actions, positions, alive
        return self.q_head(features), None
