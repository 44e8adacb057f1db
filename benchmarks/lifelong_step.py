"""The env step's cost with lifelong tasks next to one-shot tasks, LRA* driving, one process.

    python benchmarks/lifelong_step.py [--scenarios crowded_1 crowded_3] [--episodes 6]

Times `GridWorld.step` alone (LRA*'s choice and resets excluded) in episodes of both modes,
interleaved (each lifelong episode, then as many one-shot steps), so both meet the same load.
Lifelong steps add the new goals of the agents that arrive (`goal_sequences.py`: a lookup, the
refill loop once per 32 goals per agent) and their routes; one-shot steps instead end agents
and episodes, and all agents stay active. Prints the median milliseconds per step of each mode,
their ratio, goals reached per step, the share of the lifelong step time spent giving new goals
(`GridWorld._next_goals`, timed inside the same steps), and the load before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def step_times(world: GridWorld, seed: int) -> tuple[list[float], int]:
    """Seconds of each `world.step` of one LRA* episode, and the goals reached."""
    policy = LRAStarPolicy(seed=seed)
    world.reset(seed=seed)
    times, goals = [], 0
    while not world.episode_over:
        actions = policy.act(world)
        start = time.perf_counter()
        out = world.step(actions)
        times.append(time.perf_counter() - start)
        goals += int(out.reached.sum())
    return times, goals


def time_new_goals(world: GridWorld) -> list[float]:
    """Wraps the world's new-goal call; the returned list collects its seconds per call."""
    spent: list[float] = []
    inner = world._next_goals

    def timed(who):
        start = time.perf_counter()
        inner(who)
        spent.append(time.perf_counter() - start)

    world._next_goals = timed
    return spent


def main() -> None:
    """Prints one row per scenario."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_1", "crowded_3"])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--horizon", type=int, default=256)
    args = parser.parse_args()
    print(f"load before: {os.getloadavg()[0]:.2f}")
    print(
        "| scenario | one-shot ms/step | lifelong ms/step | ratio | lifelong goals/step "
        "| new goals, share of lifelong step time |"
    )
    print("|---|---|---|---|---|---|")
    for name in args.scenarios:
        worlds = {
            "one_shot": GridWorld({"scenario": name}),
            "lifelong": GridWorld({"scenario": name, "tasks": "lifelong", "horizon": args.horizon}),
        }
        new_goals = time_new_goals(worlds["lifelong"])
        times: dict[str, list[float]] = {mode: [] for mode in worlds}
        goals = 0
        for seed in range(args.episodes):
            t, g = step_times(worlds["lifelong"], seed)
            times["lifelong"] += t
            goals += g
            # One-shot episodes are short: as many as fill the same number of steps, right
            # after, so both modes meet the same load.
            k = 0
            while len(times["one_shot"]) < len(times["lifelong"]):
                times["one_shot"] += step_times(worlds["one_shot"], 1000 * seed + k)[0]
                k += 1
        steps = len(times["lifelong"])
        one, life = (1e3 * statistics.median(times[m]) for m in ("one_shot", "lifelong"))
        share = sum(new_goals) / sum(times["lifelong"])
        print(
            f"| {name} | {one:.3f} | {life:.3f} | {life / one:.2f} | {goals / steps:.2f} "
            f"| {share:.1%} |"
        )
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
