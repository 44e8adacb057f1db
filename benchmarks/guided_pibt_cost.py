"""Time per env step of LRA* + pibt and of `GuidedPIBTPolicy`'s classical options, side by side.

    python benchmarks/guided_pibt_cost.py [--scenarios crowded_1 crowded_3] [--episodes 5]

Each episode (map seed 100, seeds 50000+) is played once per policy, the policies in alternating
order, and every `act_batch` call (one world) is timed: the policy's whole decision, LRA*'s local
re-plan and the shield included. Prints the median and p90 per step in ms and the ratio of
medians to LRA* + pibt, with the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import run_episode
from rllib_abmapper.policies.guided_pibt import GuidedPIBTPolicy
from rllib_abmapper.policies.lra_star import LRAStarPolicy

POLICIES = {
    "lra_star + pibt": lambda: LRAStarPolicy(shield="pibt"),
    "+ stuck": lambda: GuidedPIBTPolicy(priority="stuck"),
    "+ stuck + re-route 2": lambda: GuidedPIBTPolicy(priority="stuck", reroute_after=2),
}


class Timed:
    """A one-world batch policy whose `act_batch` calls are timed."""

    def __init__(self, policy):
        self.policy, self.seconds = policy, []

    def episode_state(self, seed):
        return self.policy.episode_state(seed)

    def act_batch(self, worlds, states):
        start = time.perf_counter()
        out = self.policy.act_batch(worlds, states)
        self.seconds.append(time.perf_counter() - start)
        return out


def main() -> None:
    """Plays and times; prints one row per scenario and policy."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_1", "crowded_3"])
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for scenario in args.scenarios:
        world = GridWorld({"scenario": scenario, "map_seed": 100})
        timed = {name: Timed(make()) for name, make in POLICIES.items()}
        names = list(timed)
        for k in range(args.episodes):
            for name in names if k % 2 == 0 else names[::-1]:
                run_episode(world, timed[name], 50000 + k)
        base = np.median(timed[names[0]].seconds)
        for name, t in timed.items():
            ms = np.array(t.seconds) * 1e3
            print(
                f"{scenario:<12}{name:<24}{len(ms):>6} steps  median {np.median(ms):.3f} ms  "
                f"p90 {np.percentile(ms, 90):.3f} ms  ratio {np.median(t.seconds) / base:.2f}"
            )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
