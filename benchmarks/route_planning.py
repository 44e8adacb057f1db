"""What re-planning routes around finished agents costs: LRA* episodes, static vs around_finished.

    python benchmarks/route_planning.py [--scenarios crowded_1 crowded_3] [--episodes 20]

Random actions almost never finish an agent, so this drives the world with `LRAStarPolicy`
(which reads the same routes) and times whole episodes, resets included, per env step, for
`route_planning: static` and `around_finished` in alternation on the same episode seeds. It
prints the median time per step of each, their ratio, the agents re-planned per episode and both
success rates (the re-planned routes also change what LRA* does).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.lra_star import LRAStarPolicy

MODES = ("static", "around_finished")


def episode(world: GridWorld, policy: LRAStarPolicy, seed: int) -> tuple[float, int, float]:
    """(seconds per step, re-plans, success rate) of one episode."""
    start = time.perf_counter()
    world.reset(seed=seed)
    steps = 0
    while not world.episode_over:
        world.step(policy.act(world))
        steps += 1
    elapsed = time.perf_counter() - start
    return elapsed / steps, world.routes.replans, world.metrics()["success_rate"]


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_1", "crowded_3"])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--map-seed", type=int, default=100)
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"{'scenario':<12}{'static ms/step':>16}{'re-planned ms/step':>20}{'ratio':>7}"
        f"{'re-plans/episode':>18}{'success static / re-planned':>30}"
    )
    for name in args.scenarios:
        worlds = {
            mode: GridWorld({"scenario": name, "map_seed": args.map_seed, "route_planning": mode})
            for mode in MODES
        }
        policies = {mode: LRAStarPolicy(seed=0) for mode in MODES}
        for mode in MODES:  # warm-up: distance tables, allocator
            episode(worlds[mode], policies[mode], seed=0)
        runs: dict[str, list[tuple[float, int, float]]] = {mode: [] for mode in MODES}
        for k in range(args.episodes):
            for mode in MODES:  # alternate, so that load changes hit both
                runs[mode].append(episode(worlds[mode], policies[mode], seed=1000 + k))
        per_step = {m: statistics.median(r[0] for r in runs[m]) * 1e3 for m in MODES}
        replans = np.mean([r[1] for r in runs["around_finished"]])
        success = {m: 100 * np.mean([r[2] for r in runs[m]]) for m in MODES}
        rates = f"{success['static']:.1f}% / {success['around_finished']:.1f}%"
        print(
            f"{name:<12}{per_step['static']:>16.2f}{per_step['around_finished']:>20.2f}"
            f"{per_step['around_finished'] / per_step['static']:>7.2f}{replans:>18.1f}"
            f"{rates:>30}",
            flush=True,
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
