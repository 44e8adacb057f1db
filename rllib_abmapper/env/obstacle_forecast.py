"""Where the dynamic obstacles will be over the next steps, from what an observer can see.

An observer sees each obstacle's cell now and one step ago, never its goal. Obstacles walk
shortest paths to hidden goals and re-plan locally around units (`dynamic_obstacles`), so the
best cue to the next move is the last one, shaped by the walls around the obstacle: a move keeps
its heading in an aisle and turns at its end. A `MotionModel` is the table
`P(next action | last action, which of the eight neighbour cells are static-free)`, either the
learning-free `heading` model (keep the last move while it stays on the map, else stay) or a
model `fit` on the environment's own roll-outs (`fit_motion_model`).

`ObstacleForecast.occupancy` rolls each obstacle forward with that model by `samples`
deterministic particles (stratified uniforms, so the forecast is a function of the state: no
random stream is drawn and episodes replay bit for bit), and returns the `(K, H*W)` probability
that some obstacle holds each cell at each of the next `K` steps. The first step also knows a
hard rule of the world: no unit enters a cell held at the previous step, so moves into cells held
now get no mass. Obstacles are rolled independently (they do not see each other or the agents in
the forecast), which is what makes it cheap; the rollout-fitted table carries the average effect
of waiting and re-planning.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rllib_abmapper.env.grid_map import GridMap, action_deltas

__all__ = ["MotionModel", "ObstacleForecast", "fit_motion_model", "free_patterns", "last_actions"]

#: Pseudo-counts of the prior a fit starts from: `HEADING_PRIOR` on the heading model's move and
#: `PSEUDO_COUNT` on every feasible move, so a context seen rarely or never falls back to keeping
#: the heading (the best learning-free guess) and never gives a feasible move zero mass.
HEADING_PRIOR = 2.0
PSEUDO_COUNT = 0.05
#: The golden-ratio step of the particles' low-discrepancy uniforms across forecast steps.
_GOLDEN = 0.6180339887498949


def last_actions(
    before: np.ndarray, now: np.ndarray, grid_map: GridMap, connectivity: int
) -> np.ndarray:
    """`(K,)` action index of each unit's last move (`before` -> `now`, flat cells); 0 = stayed.

    A jump that is no single action (a reset, a teleport in a test) reads as staying.
    """
    deltas = action_deltas(connectivity)
    dr = grid_map.cell_rows[now] - grid_map.cell_rows[before]
    dc = grid_map.cell_cols[now] - grid_map.cell_cols[before]
    lookup = np.zeros(9, dtype=np.int64)  # (dr + 1) * 3 + (dc + 1) -> action
    lookup[(deltas[:, 0] + 1) * 3 + (deltas[:, 1] + 1)] = np.arange(len(deltas))
    single = (np.abs(dr) <= 1) & (np.abs(dc) <= 1)
    return np.where(single, lookup[np.where(single, (dr + 1) * 3 + (dc + 1), 4)], 0)


def free_patterns(neighbours: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """`(K,)` int: bit `a - 1` set where move `a` (1..A-1) from the cell is static-free."""
    free = neighbours[cells, 1:] >= 0  # (K, A - 1)
    return (free * (1 << np.arange(free.shape[1]))).sum(axis=1)


@dataclass(frozen=True)
class MotionModel:
    """`P(next action | last action, static-free pattern)` of a dynamic obstacle.

    Attributes:
        probs: `(A, 2**(A-1), A)` float64, rows sum to 1 over the feasible moves (staying is
            always feasible).
        name: `heading` or where the table was fit.
    """

    probs: np.ndarray
    name: str = "heading"

    @property
    def num_actions(self) -> int:
        """`A`, 5 or 9 (stay included)."""
        return int(self.probs.shape[0])

    @classmethod
    def heading(cls, connectivity: int = 8) -> MotionModel:
        """The learning-free model: repeat the last move where it is static-free, else stay."""
        a = len(action_deltas(connectivity))
        patterns = np.arange(2 ** (a - 1))
        probs = np.zeros((a, patterns.size, a))
        probs[0, :, 0] = 1.0
        for last in range(1, a):
            keeps = (patterns >> (last - 1)) & 1 == 1
            probs[last, keeps, last] = 1.0
            probs[last, ~keeps, 0] = 1.0
        return cls(probs, "heading")

    @classmethod
    def from_counts(cls, counts: np.ndarray, name: str = "fit") -> MotionModel:
        """A model from `(A, 2**(A-1), A)` transition counts, smoothed over feasible moves."""
        a = counts.shape[0]
        feasible = _feasible(a)  # (P, A)
        prior = HEADING_PRIOR * cls.heading(8 if a == 9 else 4).probs + PSEUDO_COUNT
        smoothed = (counts + prior) * feasible[None]
        return cls(smoothed / smoothed.sum(axis=-1, keepdims=True), name)

    @classmethod
    def shipped(cls, connectivity: int = 8) -> MotionModel:
        """The table shipped with the package, fit on crowded I roll-outs (map seeds 0-9).

        Written by `benchmarks/obstacle_forecast.py --save`; see docs/results.md for how it
        scores against the heading model on held-out maps.
        """
        if connectivity not in (4, 8):
            raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
        return cls.load(Path(__file__).with_name("motion_models") / f"obstacles_{connectivity}.npz")

    @classmethod
    def named(cls, name: str, connectivity: int = 8) -> MotionModel:
        """The model an option names: `fit` (`shipped`) or `heading`."""
        if name == "fit":
            return cls.shipped(connectivity)
        if name == "heading":
            return cls.heading(connectivity)
        raise ValueError(f"a motion model is 'fit' or 'heading', got {name!r}")

    def save(self, path: str | Path) -> None:
        """Writes the table as `.npz` (plain arrays: loading runs no code)."""
        np.savez_compressed(path, probs=self.probs, name=np.array(self.name))

    @classmethod
    def load(cls, path: str | Path) -> MotionModel:
        """Reads a table written by `save` (`allow_pickle=False`)."""
        with np.load(path, allow_pickle=False) as data:
            probs = np.asarray(data["probs"], dtype=np.float64)
            name = str(data["name"])
        a = probs.shape[0]
        if probs.shape != (a, 2 ** (a - 1), a) or a not in (5, 9):
            raise ValueError(f"{path}: not a motion model table (shape {probs.shape})")
        return cls(probs, name)


def _feasible(num_actions: int) -> np.ndarray:
    """`(2**(A-1), A)` bool: the moves each static-free pattern allows (staying always)."""
    patterns = np.arange(2 ** (num_actions - 1))
    bits = (patterns[:, None] >> np.arange(num_actions - 1)) & 1 == 1
    return np.concatenate([np.ones((patterns.size, 1), dtype=bool), bits], axis=1)


class ObstacleForecast:
    """Rolls the visible obstacles forward with a `MotionModel`.

    Args:
        grid_map: the static map.
        neighbours: `(H*W, A)` the world's neighbour table (`GridWorld.neighbours`).
        model: the motion model (`MotionModel.heading()` by default).
        horizon: `K`, steps ahead.
        samples: particles per obstacle `S`.

    Example:
        >>> from rllib_abmapper.env.grid_world import GridWorld
        >>> world = GridWorld({"scenario": "tiny", "seed": 0})
        >>> _ = world.reset()
        >>> forecast = ObstacleForecast(world.grid_map, world.neighbours, horizon=3)
        >>> occ = forecast.occupancy(world.obstacle_cells, world.previous_obstacle_cells)
        >>> occ.shape, bool((occ >= 0).all() and (occ <= 1).all())
        ((3, 81), True)
    """

    def __init__(
        self,
        grid_map: GridMap,
        neighbours: np.ndarray,
        model: MotionModel | None = None,
        horizon: int = 5,
        samples: int = 16,
    ):
        if horizon < 1 or samples < 1:
            raise ValueError(f"horizon and samples must be >= 1, got {horizon} and {samples}")
        self.grid_map = grid_map
        self.neighbours = neighbours
        a = neighbours.shape[1]
        self.model = model or MotionModel.heading(8 if a == 9 else 4)
        if self.model.num_actions != a:
            raise ValueError(
                f"the motion model has {self.model.num_actions} actions, the map's moves {a}"
            )
        self.connectivity = 8 if a == 9 else 4
        self.horizon = horizon
        self.samples = samples
        # Each cell's static-free pattern, looked up per particle and step.
        self._patterns = free_patterns(neighbours, np.arange(grid_map.num_cells))
        self._cdf = np.cumsum(self.model.probs, axis=-1)
        self._cdf[..., -1] = 1.0  # no particle falls off the end by rounding
        # One flat row per (last action, pattern): a single-index gather is the cheaper one.
        self._num_patterns = self._cdf.shape[1]
        self._cdf = self._cdf.reshape(-1, a)
        # (K, S) stratified uniforms, shifted per step so that steps do not reuse one stratum.
        strata = (np.arange(samples) + 0.5) / samples
        self._uniforms = (strata[None, :] + _GOLDEN * np.arange(horizon)[:, None]) % 1.0

    def particles(
        self, now: np.ndarray, before: np.ndarray, held: np.ndarray | None = None
    ) -> np.ndarray:
        """`(K, M, S)` flat cells of each obstacle's particles at steps 1..K.

        Args:
            now: `(M,)` flat cells of the obstacles now.
            before: `(M,)` their cells one step ago.
            held: optional `(H*W,)` bool, cells held by any unit now (no unit enters them at
                the next step); by default the obstacles' own cells.
        """
        m, s = now.size, self.samples
        out = np.empty((self.horizon, m, s), dtype=np.int64)
        if m == 0:
            return out
        if held is None:
            held = np.zeros(self.grid_map.num_cells, dtype=bool)
            held[now] = True
        uniforms = np.tile(self._uniforms, (1, m))  # (K, M*S), particle j of each obstacle
        cell = np.repeat(now, s)
        last = np.repeat(last_actions(before, now, self.grid_map, self.connectivity), s)
        for k in range(self.horizon):
            cdf = self._cdf[last * self._num_patterns + self._patterns[cell]]  # (M*S, A)
            if k == 0:  # moves into held cells are impossible: renormalise without them
                probs = np.diff(cdf, axis=1, prepend=0.0)
                target = self.neighbours[cell]
                blocked = (target >= 0) & held[np.where(target >= 0, target, 0)]
                blocked[:, 0] = False
                probs[blocked] = 0.0
                probs[:, 0] += probs.sum(axis=1) == 0  # every move blocked: it stays
                cdf = np.cumsum(probs, axis=1)
                cdf /= cdf[:, -1:]
            u = uniforms[k][:, None]
            action = np.minimum((cdf <= u).sum(axis=1), cdf.shape[1] - 1)
            step = self.neighbours[cell, action]
            moved = step >= 0
            cell = np.where(moved, step, cell)
            last = np.where(moved, action, 0)
            out[k] = cell.reshape(m, s)
        return out

    def occupancy(
        self, now: np.ndarray, before: np.ndarray, held: np.ndarray | None = None
    ) -> np.ndarray:
        """`(K, H*W)` float32: expected number of obstacles on each cell at steps 1..K, capped at 1.

        Args are those of `particles`. The sum over obstacles of each one's probability of
        being on the cell bounds the probability that some obstacle is there from above, and
        equals it where at most one obstacle can reach the cell; it costs one bincount of the
        `K * M * S` particles instead of a `(K, M, H*W)` product.
        """
        cells = self.particles(now, before, held)  # (K, M, S)
        k, _, s = cells.shape
        c = self.grid_map.num_cells
        flat = (cells + (np.arange(k) * c)[:, None, None]).ravel()
        expected = np.bincount(flat, minlength=k * c).reshape(k, c) / s
        return np.minimum(expected, 1.0).astype(np.float32)


def fit_motion_model(
    trajectories: list[np.ndarray], grid_maps: list[GridMap], connectivity: int = 8
) -> MotionModel:
    """Fits `P(next | last, pattern)` from recorded obstacle trajectories.

    Args:
        trajectories: per world, a `(T, M)` array of the obstacles' flat cells at each step.
        grid_maps: the static map of each world.
        connectivity: 4 or 8.

    Returns:
        The smoothed model (`MotionModel.from_counts`).
    """
    a = len(action_deltas(connectivity))
    counts = np.zeros((a, 2 ** (a - 1), a))
    for cells, gm in zip(trajectories, grid_maps, strict=True):
        if cells.shape[0] < 3:
            continue
        table = gm.neighbours(connectivity)
        last = last_actions(cells[:-2].ravel(), cells[1:-1].ravel(), gm, connectivity)
        nxt = last_actions(cells[1:-1].ravel(), cells[2:].ravel(), gm, connectivity)
        pattern = free_patterns(table, cells[1:-1].ravel())
        np.add.at(counts, (last, pattern, nxt), 1.0)
    return MotionModel.from_counts(counts, f"fit on {len(trajectories)} worlds")
