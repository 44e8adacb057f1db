"""Agent-steps per second of the core world with random actions, per scenario, one process.

    python benchmarks/env_throughput.py [--scenarios crowded_3 ...] [--repeats 5] [--seconds 3]

One agent-step is one agent of one env step, observations for every agent included (what an
RLlib EnvRunner pays). Each repeat runs whole episodes (resets included) for about `--seconds`;
the table shows the median and the range over repeats, and the machine's load before and after.

Side by side, in the same run: the time to cut every agent's observation window with the
package's single fancy index versus a Python loop over agents (`--no-baseline` to skip); the
ratio is what vectorizing that part of the observation code buys.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from rllib_abmapper.env.config import SCENARIOS
from rllib_abmapper.env.grid_world import GridWorld


def loop_windows(world: GridWorld) -> np.ndarray:
    """The naive baseline: each agent's `(C, V, V)` window sliced out one agent at a time."""
    obs = world.observer
    v = obs.size
    out = np.empty((world.num_agents, obs.num_channels, v, v), dtype=np.float32)
    for i, cell in enumerate(world.hist[0].tolist()):
        r, c = divmod(cell, world.grid_map.width)
        out[i] = obs._layers[r : r + v, c : c + v].transpose(2, 0, 1)
    return out


def vector_windows(world: GridWorld) -> np.ndarray:
    """The package's way: one fancy index into a sliding-window view."""
    here = world.hist[0]
    return world.observer._windows[world.grid_map.cell_rows[here], world.grid_map.cell_cols[here]]


def measure(world: GridWorld, seconds: float, rng: np.random.Generator) -> float:
    """Agent-steps per second over whole episodes for about `seconds`."""
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        world.reset(seed=int(rng.integers(1 << 31)))
        while not world.episode_over:
            world.step(rng.integers(0, world.num_actions, world.num_agents))
            steps += world.num_agents
    return steps / (time.perf_counter() - start)


def time_call(fn, world: GridWorld, repeats: int = 200) -> float:
    """Median microseconds of `fn(world)`."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(world)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--no-baseline", action="store_true")
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    header = f"{'scenario':<12}{'agents':>7}{'median agent-steps/s':>22}{'range':>22}"
    if not args.no_baseline:
        header += f"{'windows: ours us':>18}{'loop us':>10}{'ratio':>8}"
    print(header)
    rng = np.random.default_rng(0)
    for name in args.scenarios:
        world = GridWorld({"scenario": name, "seed": 0})
        measure(world, 0.5, rng)  # warm-up: caches, allocator, branch predictors
        ours = [measure(world, args.seconds, rng) for _ in range(args.repeats)]
        line = (
            f"{name:<12}{world.num_agents:>7}{statistics.median(ours):>22,.0f}"
            f"{f'{min(ours):,.0f} - {max(ours):,.0f}':>22}"
        )
        if not args.no_baseline:
            world.reset(seed=0)
            assert np.array_equal(vector_windows(world), loop_windows(world))
            fast, slow = time_call(vector_windows, world), time_call(loop_windows, world)
            line += f"{fast:>18.1f}{slow:>10.1f}{slow / fast:>8.1f}"
        print(line, flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
