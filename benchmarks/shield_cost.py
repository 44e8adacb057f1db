"""What the PIBT shield costs per env step, beside the one-step yield rule, in the same run.

    python benchmarks/shield_cost.py [--scenarios crowded_3 crowded_1] [--episodes 10]

The worlds are driven by LRA* (yielding) from held-out map seed 100, so the states are those of
real episodes (crowded aisles, finished agents). At every step each shield settles the same
preferences, LRA*-like scores (minus the route distance of each move, plus noise): `yield_moves`
on each agent's best move, `pibt_actions` alone, and `pibt_team` (the policies' PIBT shield:
slack priorities, obstacle pushes and blocked cells built from the world, then `pibt_actions`),
called in turn on the same state. It prints the median and 90th percentile milliseconds per step
of each, the ratio of medians to `yield_moves`, and the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import yield_moves
from rllib_abmapper.env.pibt_shield import pibt_actions, slack_priority
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.policies.shielding import pibt_team

SHIELDS = ("yield_moves", "pibt_actions", "pibt_team")


def preferences(world: GridWorld, rng: np.random.Generator) -> np.ndarray:
    """`(N, A)` LRA*-like scores: minus each move's route distance, plus noise; -inf off-map."""
    cand = world.neighbours[world.cells]
    dist = world.route_distance(np.where(cand >= 0, cand, world.cells[:, None]))
    score = -dist + 0.5 * rng.random(cand.shape)
    return np.where(cand >= 0, score, -np.inf)


def time_step(world: GridWorld, rng: np.random.Generator) -> dict[str, float]:
    """Seconds each shield takes on the world's current state."""
    pref = preferences(world, rng)
    uniforms = rng.random(world.num_agents)
    cells, gm = world.cells, world.grid_map
    blocked = np.zeros(gm.num_cells, dtype=bool)
    blocked[world.obstacle_cells] = True
    blocked[cells[~world.active]] = True
    calls = {
        "yield_moves": lambda: yield_moves(
            cells, pref.argmax(1), world.neighbours, uniforms, gm, world.active
        ),
        "pibt_actions": lambda: pibt_actions(
            cells,
            pref,
            slack_priority(world.budget - world.t, world.route_distance(cells), uniforms),
            world.neighbours,
            gm,
            blocked,
            world.active,
        ),
        "pibt_team": lambda: pibt_team(world, pref, uniforms),
    }
    out = {}
    for name, call in calls.items():
        start = time.perf_counter()
        call()
        out[name] = time.perf_counter() - start
    return out


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_3", "crowded_1"])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--map-seed", type=int, default=100)
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    header = "".join(f"{name + ' ms (p90)':>24}" for name in SHIELDS)
    print(f"{'scenario':<12}{'agents':>7}{'steps':>7}{header}{'pibt_team / yield':>20}")
    for name in args.scenarios:
        world = GridWorld({"scenario": name, "map_seed": args.map_seed})
        driver, rng = LRAStarPolicy(seed=0), np.random.default_rng(0)
        world.reset(seed=0)
        time_step(world, rng)  # warm-up: the shield's cached tables
        times: dict[str, list[float]] = {s: [] for s in SHIELDS}
        for seed in range(args.episodes):
            world.reset(seed=50000 + seed)
            while not world.episode_over:
                for shield, seconds in time_step(world, rng).items():
                    times[shield].append(seconds)
                world.step(driver.act(world))
        ms = {s: np.percentile(np.array(v) * 1e3, [50, 90]) for s, v in times.items()}
        cols = "".join(f"{f'{m[0]:.3f} ({m[1]:.3f})':>24}" for m in ms.values())
        ratio = ms["pibt_team"][0] / ms["yield_moves"][0]
        print(f"{name:<12}{world.num_agents:>7}{len(times['pibt_team']):>7}{cols}{ratio:>19.1f}x")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
