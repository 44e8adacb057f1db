"""What `abmapper bound` costs per episode, and what planning all agents at once saves.

    python benchmarks/hindsight_bound.py [--scenarios crowded_1 crowded_3] [--episodes 20]

For each episode (map `--map-seed`, seeds 0, 1, ...; never the held-out ones) it records an LRA*
episode and times the parts of `HindsightRunner.episode`: the recorded LRA* episode, the
single-agent bound with every agent as one bit of a byte array (one reachability step per time
step for all agents, as shipped), the same bound one agent at a time (a Python loop over agents,
each a bool vector), the prioritized reference and the rule check. It prints the medians over
episodes, the ratio loop / all-at-once (both measured side by side on the same records, in
alternating order) and checks that the two bounds agree.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from rllib_abmapper.hindsight.bound import hindsight_bound
from rllib_abmapper.hindsight.plan_check import check_plan
from rllib_abmapper.hindsight.prioritized import prioritized_plans
from rllib_abmapper.hindsight.recording import EpisodeRecord, record_episode
from rllib_abmapper.hindsight.runs import HindsightRunner
from rllib_abmapper.hindsight.space_time import Occupancy, SpaceTimeMoves


def bound_one_by_one(
    record: EpisodeRecord, moves: SpaceTimeMoves, obstacles: Occupancy
) -> np.ndarray:
    """`(N,)` earliest arrivals (-1: none in budget), one agent's search after the other."""
    arrival = np.full(record.starts.size, -1, dtype=np.int64)
    for i in range(record.starts.size):
        reach = np.zeros(moves.num_cells, dtype=bool)
        reach[record.starts[i]] = True
        for t in range(1, int(record.budgets[i]) + 1):
            held = obstacles.held
            reach = moves.step(reach, held[t - 1], held[t], obstacles.crossing[t])
            if reach[record.goals[i]]:
                arrival[i] = t
                break
    return arrival


def timed(fn, *args):
    """(result, seconds) of one call."""
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_1", "crowded_3"])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--map-seed", type=int, default=0)
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"{'scenario':<12}{'LRA* ep. ms':>12}{'bound ms':>10}{'one-by-one ms':>15}{'ratio':>7}"
        f"{'prioritized ms':>16}{'check ms':>10}"
    )
    for name in args.scenarios:
        runner = HindsightRunner({"scenario": name, "map_seed": args.map_seed})
        world, moves = runner.world, runner.moves
        runner.episode(10_000)  # warm-up: distance tables, allocator
        times: dict[str, list[float]] = {k: [] for k in ("lra", "bound", "loop", "pp", "check")}
        for k in range(args.episodes):
            record, seconds = timed(record_episode, world, runner.policy, k)
            times["lra"].append(seconds)
            obstacles = Occupancy.of_trajectories(record.obstacle_cells, world.grid_map)
            pair = {
                "bound": lambda r, m, o: hindsight_bound(r, m, o).arrival,
                "loop": bound_one_by_one,
            }
            arrivals = {}
            for key in list(pair) if k % 2 == 0 else list(pair)[::-1]:
                arrivals[key], seconds = timed(pair[key], record, moves, obstacles)
                times[key].append(seconds)
            assert (arrivals["bound"] == arrivals["loop"]).all(), "the two bounds disagree"
            goal_distance = world.oracle.dist[world.oracle.slots(record.goals)]
            plan, seconds = timed(prioritized_plans, record, moves, goal_distance, obstacles)
            times["pp"].append(seconds)
            args_check = (record, plan.paths, plan.ends, plan.reached, world.grid_map)
            (count, _), seconds = timed(check_plan, *args_check, world.neighbours)
            times["check"].append(seconds)
            assert count == 0
        med = {key: 1000 * statistics.median(v) for key, v in times.items()}
        print(
            f"{name:<12}{med['lra']:>12.1f}{med['bound']:>10.2f}{med['loop']:>15.2f}"
            f"{med['loop'] / med['bound']:>7.1f}{med['pp']:>16.1f}{med['check']:>10.1f}"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
