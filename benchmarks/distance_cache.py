"""What the distance cache's pinning costs: world steps and resets per second, small and large maps.

    python benchmarks/distance_cache.py [--repeats 5] [--seconds 2]

Two cases, each with two worlds on one map stepped in turns (what an EnvRunner with two envs, or a
batched evaluation, does): crowded I (its oracle holds every free cell's tables, so nothing is
ever pinned) and a 160 x 160 random map with 50 agents and 30 obstacles (20,480 free cells, 2,621
rows at the default 512 MiB: rows are recycled and every reader pins its own). Steps and resets
are timed apart (this process's CPU time): steps are the hot path the pinning must leave alone,
resets compute the new goals' tables. Run it with two checkouts' packages to compare them (before
the fix, worlds on the large map read wrong rows, so only its timings compare).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld

CASES = {
    "crowded I (fits)": {"scenario": "crowded_1"},
    "160x160 random (recycles)": {
        "scenario": "crowded_1",
        "map_generator": "random",
        "map_height": 160,
        "map_width": 160,
        "obstacle_density": 0.2,
        "num_agents": 50,
        "num_dynamic_obstacles": 30,
    },
}


def measure(worlds: list[GridWorld], seconds: float, rng: np.random.Generator) -> tuple[float, ...]:
    """`(agent-steps per step-second, resets per reset-second)` over about `seconds` of steps."""
    step_time = reset_time = 0.0
    steps = resets = 0
    turn = 0
    while step_time < seconds:
        world = worlds[turn % len(worlds)]
        turn += 1
        if world.episode_over:
            start = time.process_time()
            world.reset(seed=int(rng.integers(1 << 31)))
            reset_time += time.process_time() - start
            resets += 1
        for _ in range(5):  # a few steps per turn, as envs stepped in turns
            if world.episode_over:
                break
            actions = rng.integers(0, world.num_actions, world.num_agents)
            start = time.process_time()
            world.step(actions)
            step_time += time.process_time() - start
            steps += world.num_agents
    return steps / step_time, resets / max(reset_time, 1e-9)


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; CPU clock; load average before: {load()}")
    rng = np.random.default_rng(0)
    worlds = {name: [GridWorld({**cfg, "seed": s}) for s in (1, 2)] for name, cfg in CASES.items()}
    for pair in worlds.values():
        measure(pair, 0.5, rng)  # warm-up: tables of the first goals
    rates: dict[str, list[tuple[float, ...]]] = {name: [] for name in worlds}
    for _ in range(args.repeats):
        for name, pair in worlds.items():
            rates[name].append(measure(pair, args.seconds, rng))
    print(f"{'case':<28}{'agent-steps/s':>14}{'range':>20}{'resets/s':>10}")
    for name, runs in rates.items():
        steps = [s for s, _ in runs]
        spread = f"{min(steps):,.0f} - {max(steps):,.0f}"
        resets = statistics.median(r for _, r in runs)
        print(f"{name:<28}{statistics.median(steps):>14,.0f}{spread:>20}{resets:>10.1f}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
