"""How well each motion model forecasts the dynamic obstacles, on maps it was not fit on.

Records obstacle trajectories while LRA* drives the agents (obstacles react to agents, so the
agents must act), fits `P(next | last, pattern)` on training map seeds, and scores each model on
held-out map seeds: the mean probability its forecast gives to each obstacle's true cell 1..K
steps ahead, and how often the most likely cell at step 1 is the true one.

    python benchmarks/obstacle_forecast.py --scenario crowded_1 --fit-maps 0-9 --test-maps 100-104

The shipped tables (`MotionModel.shipped`) were written by this script with `--episodes 10
--save rllib_abmapper/env/motion_models/obstacles_8.npz` (and `--connectivity 4 ... _4.npz`).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.obstacle_forecast import MotionModel, ObstacleForecast, fit_motion_model
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def seed_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def record(config: dict, map_seed: int, episodes: int, seed: int) -> tuple[GridWorld, list]:
    """The world of `map_seed` and `(T + 1, M)` obstacle cells of each episode."""
    world = GridWorld({**config, "map_seed": map_seed})
    policy = LRAStarPolicy(seed=seed)
    runs = []
    for k in range(episodes):
        world.reset(seed=seed + 1000 * map_seed + k)
        cells = [world.obstacle_cells.copy()]
        while not world.episode_over:
            world.step(policy.act(world))
            cells.append(world.obstacle_cells.copy())
        runs.append(np.stack(cells))
    return world, runs


def score(world: GridWorld, runs: list, model: MotionModel, horizon: int) -> np.ndarray:
    """`(3, K)`: per step ahead, the mean probability of each obstacle's true cell, the hit rate
    of its most likely cell, and the Brier score of the occupancy map (summed over cells, per
    obstacle; lower is better, a proper score, unlike the first two)."""
    forecast = ObstacleForecast(world.grid_map, world.neighbours, model, horizon, samples=32)
    c = world.grid_map.num_cells
    prob, top1, brier, count = np.zeros(horizon), np.zeros(horizon), np.zeros(horizon), 0
    for cells in runs:
        for t in range(1, cells.shape[0] - horizon):
            parts = forecast.particles(cells[t], cells[t - 1])  # (K, M, S)
            truth = cells[t + 1 : t + 1 + horizon]  # (K, M)
            prob += (parts == truth[:, :, None]).mean(axis=2).sum(axis=1)
            for k in range(horizon):
                mode = np.array([np.bincount(row).argmax() for row in parts[k]])
                top1[k] += float((mode == truth[k]).sum())
            occ = forecast.occupancy(cells[t], cells[t - 1])  # (K, H*W)
            true_occ = np.zeros((horizon, c))
            true_occ[np.arange(horizon)[:, None], truth] = 1.0
            brier += ((occ - true_occ) ** 2).sum(axis=1)
            count += cells.shape[1]
    return np.stack([prob, top1, brier]) / count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="crowded_1")
    parser.add_argument("--fit-maps", default="0-9")
    parser.add_argument("--test-maps", default="100-104")
    parser.add_argument("--episodes", type=int, default=10, help="per map")
    parser.add_argument("--horizon", type=int, default=5)
    parser.add_argument("--connectivity", type=int, choices=(4, 8), default=8)
    parser.add_argument("--save", help="write the fitted table here (.npz)")
    args = parser.parse_args()
    config = {
        "scenario": args.scenario,
        "agent_conflicts": "yield",
        "connectivity": args.connectivity,
    }
    print(f"load {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    fit_worlds, fit_runs = [], []
    for m in seed_range(args.fit_maps):
        world, runs = record(config, m, args.episodes, 20000)
        fit_worlds += [world.grid_map] * len(runs)
        fit_runs += runs
    fitted = fit_motion_model(fit_runs, fit_worlds, args.connectivity)
    transitions = sum(r.shape[0] * r.shape[1] for r in fit_runs)
    print(f"fit on {transitions} obstacle-steps in {time.perf_counter() - t0:.1f} s")
    if args.save:
        fitted.save(args.save)
    stay = np.zeros_like(fitted.probs)
    stay[..., 0] = 1.0
    models = {
        "stay": MotionModel(stay, "stay"),
        "heading": MotionModel.heading(args.connectivity),
        "fit": fitted,
    }
    totals = {name: [] for name in models}
    for m in seed_range(args.test_maps):
        world, runs = record(config, m, args.episodes, 60000)
        for name, model in models.items():
            totals[name].append(score(world, runs, model, args.horizon))
    steps = " ".join(f"{'t+' + str(k + 1):>6}" for k in range(args.horizon))
    for i, what in enumerate(("P(true cell)", "top-1 hit", "Brier / obstacle")):
        print(f"{what:<17}{steps}")
        for name, rows in totals.items():
            mean = np.mean(rows, axis=0)[i]
            print(f"  {name:<15}" + " ".join(f"{v:6.3f}" for v in mean))


if __name__ == "__main__":
    main()
