"""The centralized critic: each agent attends to the state-action encodings of its z nearest.

For agent j: `Q_j(o, a) = f(h(o_j), x_j)` with `x_j = sum_i alpha_i v_i` over the `z` live agents
`i != j` nearest to j by Euclidean distance, `e_i = g(o_i, a_i)` a one-layer state-action
encoding, keys/values from `e_i`, the query from `h(o_j)`, and
`alpha = softmax(q k^T / sqrt(d_k))` per head (SPEC section 1, MAAC-style). It outputs Q for all of
j's own actions in one pass. Agents outside the z nearest are never gathered, so they have exactly
zero influence on `Q_j`.

Who is among j's z nearest depends on the observation only (positions and who is alive), not on
any weight: `neighbour_mask` computes it once for a batch, and `forward(..., allowed=...)` takes
it, so the Learner's gradient steps over the same rows (4 epochs) need not redo the top-k.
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


def neighbour_mask(positions: torch.Tensor, alive: torch.Tensor, z: int) -> torch.Tensor:
    """`(B, N, N)` bool: `[b, j, i]` is True where i is among j's z nearest live others.

    Args:
        positions: `(B, N, 2)` cells.
        alive: `(B, N)` bool.
        z: neighbours per agent.
    """
    index, valid = nearest_neighbours(positions, alive, z)  # (B, N, k)
    b, n, _ = index.shape
    allowed = torch.zeros(b, n, n, dtype=torch.bool, device=positions.device)
    return allowed.scatter_(2, index, valid)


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
        need_weights: bool = False,
        allowed: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Q-values `(B, N, A)` and, if `need_weights`, the attention weights `(B, N, heads, k)`.

        Args:
            features: `(B, N, F)` state encodings `h(o_i)`.
            actions: `(B, N)` int actions taken (the neighbours' enter `e_i`).
            positions: `(B, N, 2)` cells, for the nearest-neighbour choice.
            alive: `(B, N)` bool; finished agents are nobody's neighbours.
            need_weights: also return the weights over each agent's k neighbours (diagnostics).
            allowed: `(B, N, N)` bool, `neighbour_mask(positions, alive, z)` computed before
                (the same values; None computes it here).
        """
        b, n, _ = features.shape
        if allowed is None:
            allowed = neighbour_mask(positions, alive, self.z)
        onehot = F.one_hot(actions.long(), self.num_actions).to(features.dtype)
        e = self.state_action(torch.cat([features, onehot], dim=-1))  # (B, N, D)
        d = e.shape[-1]
        # (B, N, D) -> (B, heads, N, head_dim) for attention over the agents of a row.
        q = self.query(features).reshape(b, n, self.heads, self.head_dim).transpose(1, 2)
        keys = self.key(e).reshape(b, n, self.heads, self.head_dim).transpose(1, 2)
        vals = self.value(e).reshape(b, n, self.heads, self.head_dim).transpose(1, 2)
        # Agent j may attend to agent i only if i is among j's z nearest: a (B, N, N) mask.
        # Masked scores are -inf before the softmax, so non-neighbours get weight exactly 0 (and
        # zero gradient); an agent with no live neighbour gets a zero context. Dense masked
        # attention in one fused kernel is several times faster on CPU than gathering the
        # (B, N, z, D) neighbour tensors.
        context = F.scaled_dot_product_attention(q, keys, vals, attn_mask=allowed.unsqueeze(1))
        context = context.transpose(1, 2).reshape(b, n, d)  # (B, N, D)
        # Some SDPA backends return NaN rather than 0 for a row with nothing to attend to.
        context = torch.where(allowed.any(-1, keepdim=True), context, 0.0)
        q_values = self.q_head(torch.cat([features, context], dim=-1))
        if not need_weights:
            return q_values, None
        index, valid = nearest_neighbours(positions, alive, self.z)  # (B, N, k)
        scores = (q.transpose(1, 2).unsqueeze(2) * _gather_rows(keys.transpose(1, 2), index)).sum(
            -1
        ) / math.sqrt(self.head_dim)  # (B, N, k, heads)
        scores = scores.masked_fill(~valid.unsqueeze(-1), -math.inf)
        alpha = torch.nan_to_num(torch.softmax(scores, dim=2), nan=0.0) * valid.unsqueeze(-1)
        return q_values, alpha.permute(0, 1, 3, 2)


def _gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """`x` `(B, N, ...)` at `index` `(B, N, k)` -> `(B, N, k, ...)`."""
    b, n, k = index.shape
    rows = (index + torch.arange(b, device=index.device).view(b, 1, 1) * n).reshape(-1)
    return x.reshape(b * n, *x.shape[2:])[rows].reshape(b, n, k, *x.shape[2:])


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
        need_weights: bool = False,
        allowed: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, None]:
        """Q-values `(B, N, A)` (the other arguments are unused)."""
        del actions, positions, alive, need_weights, allowed
        return self.q_head(features), None
