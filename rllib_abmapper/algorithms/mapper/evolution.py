"""Mapper's evolutionary step: weak agents take the best agent's weights.

Every `evolution_interval` episodes (100 in the paper), with `R_i` agent i's return summed over the
episodes of the interval, agent i is replaced by the best agent `b = argmax R` with probability

    p_i = 1 - exp(-2 (R_max - R_i) / (R_max - R_min))

(0 for the best, `1 - e^-2 ~ 0.865` for the worst; no one is replaced when all returns tie).

Copy semantics: a replaced agent becomes a full clone of the best agent, its network weights
*and* its Adam moments (`exp_avg`, `exp_avg_sq`), so it continues exactly as the best agent
would. Adam's step counter is one scalar per stacked tensor, shared by all agents, and stays.
The best agent is never written.

The pure functions here are used by the learners of `Mapper` and `MapperAttention`
(`mapper_learner.EvolutionLearnerMixin`).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch


def replacement_probabilities(returns: np.ndarray) -> np.ndarray:
    """`(N,)` probabilities that each agent takes the best agent's weights.

    Args:
        returns: `(N,)` summed returns over the interval.

    Returns:
        `1 - exp(-2 (R_max - R_i) / (R_max - R_min))`, all zeros when `R_max == R_min`.
    """
    r = np.asarray(returns, dtype=np.float64)
    spread = float(r.max() - r.min()) if r.size else 0.0
    if not np.isfinite(spread) or spread <= 0.0:
        return np.zeros_like(r)
    return 1.0 - np.exp(-2.0 * (r.max() - r) / spread)


def evolution_sources(returns: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """`(N,)` int: the agent whose weights each agent has after the step (itself or the best).

    The best agent (the first one at `R_max`) keeps its own weights with certainty: its
    probability is exactly 0 and it is excluded explicitly as well.
    """
    r = np.asarray(returns, dtype=np.float64)
    best = int(np.argmax(r))
    replace = rng.random(r.shape[0]) < replacement_probabilities(r)
    replace[best] = False
    return np.where(replace, best, np.arange(r.shape[0]))


@torch.no_grad()
def copy_agent_slices(tensors: Iterable[torch.Tensor], sources: np.ndarray | torch.Tensor) -> None:
    """`t[i] = t[sources[i]]` along the leading agent axis of every tensor, in place."""
    src = torch.as_tensor(np.asarray(sources), dtype=torch.long)
    moved = src != torch.arange(src.shape[0])
    if not bool(moved.any()):
        return
    targets = torch.nonzero(moved).squeeze(-1)
    for t in tensors:
        if t.ndim == 0 or t.shape[0] != src.shape[0]:
            continue  # Adam's step counter (shared), or a tensor without an agent axis
        idx_t, idx_s = targets.to(t.device), src[targets].to(t.device)
        t[idx_t] = t[idx_s]


def optimizer_state_tensors(
    optimizer: torch.optim.Optimizer, params: Iterable[torch.nn.Parameter]
) -> list[torch.Tensor]:
    """The per-parameter state tensors (Adam's moments) of `params` in `optimizer`."""
    out: list[torch.Tensor] = []
    for p in params:
        state = optimizer.state.get(p, {})
        out.extend(v for v in state.values() if isinstance(v, torch.Tensor) and v.ndim > 0)
    return out
