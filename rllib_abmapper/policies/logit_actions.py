"""A learned actor's actions from its logits: greedy or sampled, alike in a batch and alone.

Numpy only, shared by `policies.checkpoint.CheckpointPolicy` (an RLlib module) and
`policies.exported.ExportedPolicy` (an exported ONNX / TorchScript actor).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.shielding import shield_team

__all__ = ["DECISION_MARGIN", "LogitsFn", "choose_actions", "decide"]

#: `logits_of(worlds)`: `(B, N, A)` logits of the worlds' last observations, `(B, N)` bool alive.
LogitsFn = Callable[[Sequence[GridWorld]], tuple[np.ndarray, np.ndarray]]

#: Relative margin under which a decision made from a batched forward is made again from the
#: world's own forward. Batched and one-world forwards of the same observation differ by float
#: rounding (measured: at most 6e-8 on logits of magnitude about 1, crowded I and III, B = 1 vs
#: 16); a decision can only differ where its margin is below twice that.
DECISION_MARGIN = 4e-6


def choose_actions(
    logits: np.ndarray, uniforms: np.ndarray | None, alive: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy or inverse-CDF sampled actions, and the worlds where a decision was close.

    Args:
        logits: `(B, N, A)` float32 logits (blocked moves at -1e9 get probability 0).
        uniforms: `(B, N)` uniforms in [0, 1) for sampling, or None for greedy actions.
        alive: `(B, N)` bool, agents whose actions matter.

    Returns:
        `(B, N)` int64 actions (0 for agents not alive: only live rows are computed), and
        `(B,)` bool: some live agent's decision is within `DECISION_MARGIN` (scaled by the
        largest logit) of another action.
    """
    b, n, a = logits.shape
    live = alive.reshape(-1)
    z = logits.reshape(b * n, a)[live].astype(np.float64)  # (K, A), the live rows
    tol = DECISION_MARGIN * (1.0 + np.abs(np.where(z > -1e8, z, 0.0)).max(-1))  # (K,)
    if uniforms is None:
        chosen = z.argmax(-1)
        top = np.take_along_axis(z, chosen[:, None], -1)[:, 0]
        np.put_along_axis(z, chosen[:, None], -np.inf, -1)
        close = top - z.max(-1) < tol
    else:
        u = uniforms.reshape(-1)[live][:, None]
        p = np.exp(z - z.max(-1, keepdims=True))
        c = np.cumsum(p, -1)
        c /= c[:, -1:]
        # The first action whose cumulative probability passes u; zero-probability (masked)
        # actions never are, as their cumulative value equals the one before.
        chosen = (c <= u).sum(-1)
        close = (np.abs(c[:, :-1] - u) < tol[:, None]).any(-1)
    actions = np.zeros(b * n, dtype=np.int64)
    actions[live] = chosen
    unsure = np.zeros(b * n, dtype=bool)
    unsure[live] = close
    return actions.reshape(b, n), unsure.reshape(b, n).any(-1)


def _order_close(logits: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """`(B,)` bool: two unmasked logits of a live agent within `DECISION_MARGIN` of each other.

    The PIBT shield follows an agent's whole preference order, not only its first action.
    """
    z = np.sort(logits.astype(np.float64), axis=-1)
    tol = DECISION_MARGIN * (1.0 + np.abs(np.where(z > -1e8, z, 0.0)).max(-1, keepdims=True))
    gaps = np.diff(z, axis=-1)
    close = (gaps < tol) & (z[..., :-1] > -1e8)  # masked moves (-1e9) tie exactly, harmlessly
    return (close.any(-1) & alive).any(-1)


def decide(
    worlds: Sequence[GridWorld],
    logits_of: LogitsFn,
    uniforms: np.ndarray | None,
    priorities: np.ndarray | None,
    shield: str,
    exact_of: LogitsFn | None = None,
) -> np.ndarray:
    """`(B, N)` actions of a learned actor for `B` worlds, through `shield`.

    Args:
        worlds: the worlds, before their step.
        logits_of: the actor (`LogitsFn`).
        uniforms: `(B, N)` uniforms for sampled actions, or None for greedy ones.
        priorities: `(B, N)` uniforms of the shield (yielding priorities, PIBT's tie-breaks);
            unused with `shield="none"`.
        shield: one of `policies.shielding.SHIELDS`.
        exact_of: the actor whose one-world logits every decision must agree with, when
            `logits_of` only approximates it (a leaner pass); None: `logits_of` itself.

    Returns:
        `(B, N)` int64 actions, world `b`'s those of its own forward (a decision, or with PIBT
        a preference order, within float rounding is made again from the world alone);
        finished agents stay (0: the world ignores their actions, and their logits need not be
        computed).
    """
    logits, alive = logits_of(worlds)
    actions, unsure = choose_actions(logits, uniforms, alive)
    if shield == "pibt":
        unsure |= _order_close(logits, alive)
    if len(worlds) > 1 or exact_of is not None:
        # A decision this close to flipping is made again from the world's own forward,
        # the one-world computation, so batching never changes an action.
        for b in np.flatnonzero(unsure):
            one, _ = (exact_of or logits_of)([worlds[b]])
            u = None if uniforms is None else uniforms[b : b + 1]
            actions[b] = choose_actions(one, u, alive[b : b + 1])[0][0]
            logits[b] = one[0]
    if shield != "none" and priorities is not None:
        for b, world in enumerate(worlds):
            actions[b] = shield_team(world, actions[b], logits[b], shield, priorities[b])
    return actions
