"""LRA* on the map families and under both diagonal-corner rules, with the moves that cut corners.

    python benchmarks/map_families.py corners [--map-seeds 100 101 102 103 104] [--episodes 100]
    python benchmarks/map_families.py families [--map-seeds ...] [--episodes 50]
    python benchmarks/map_families.py generate [--side 65] [--repeats 20]

`corners` plays LRA* (yielding, `abmapper evaluate --policy lra_star`) on crowded I under
`diagonal_corners: cut` and `forbid`, on the same episodes, and counts per episode the agent and
obstacle moves that pass a static cell beside a diagonal (a cut corner) and those that pass two
(a squeeze between obstacles touching at a corner). `families` plays LRA* with 35 agents and 30
dynamic obstacles on a maze, rooms and random map (`FAMILIES`). `generate` times map generation
per family. Episode `k` of a map is the world reset with seed `--seed + k` and LRA* seeded as
`abmapper evaluate` seeds it, so `abmapper evaluate --policy lra_star --scenario crowded_1 --set
map_seed=M --set diagonal_corners=forbid --seed 50000` replays a row. Means come with 95%
intervals over episodes (normal approximation), differences paired over shared episodes. Each
map's line is printed as it ends; `--json FILE` also writes one JSON line per episode.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.map_generator import generate_map
from rllib_abmapper.evaluation import run_episode
from rllib_abmapper.policies.lra_star import LRAStarPolicy

#: The env_config of each family in `families` (crowded I's tasks and obstacles otherwise).
FAMILIES: dict[str, dict[str, Any]] = {
    "maze": {"map_generator": "maze", "map_height": 33, "map_width": 33},
    "rooms": {"map_generator": "rooms", "map_height": 32, "map_width": 32},
    "random": {
        "map_generator": "random",
        "map_height": 48,
        "map_width": 48,
        "obstacle_density": 0.2,
    },
}
TEAM = {"scenario": "crowded_1", "num_agents": 35, "num_dynamic_obstacles": 30}
CORNER_KEYS = ("agent_cuts", "agent_squeezes", "obstacle_cuts", "obstacle_squeezes")


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def mean_ci(values: list[float]) -> str:
    """`mean +- 95% interval` of a list (normal approximation)."""
    arr = np.asarray(values, dtype=np.float64)
    ci = 1.96 * arr.std(ddof=1) / math.sqrt(arr.size) if arr.size > 1 else float("nan")
    return f"{arr.mean():.4f} +- {ci:.4f}"


class CornerCounter:
    """`on_step` callback of `run_episode`: counts corner moves of agents and obstacles."""

    def __init__(self) -> None:
        self.counts = np.zeros(len(CORNER_KEYS), dtype=np.int64)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, world: GridWorld) -> None:
        cells = (world.cells.copy(), world.obstacle_cells.copy())
        if world.t == 0:
            self._last = cells
            return
        assert self._last is not None
        for k, (before, now) in enumerate(zip(self._last, cells, strict=True)):
            beside = world.grid_map.corner_cells(before, now)
            self.counts[2 * k] += int((beside > 0).sum())
            self.counts[2 * k + 1] += int((beside == 2).sum())
        self._last = cells


def play(
    config: dict[str, Any],
    args: argparse.Namespace,
    extra: dict[str, Any],
    out: Any,
    describe: Callable[[list[dict[str, Any]]], str],
    count_corners: bool,
) -> list[dict[str, Any]]:
    """LRA* on each map of `args.map_seeds`: one record per episode (success, seconds, corner
    counts if asked: counting is not timed apart), written to `out` as it ends;
    `describe(records of one map)` is printed per map."""
    rows = []
    for map_seed in args.map_seeds:
        world = GridWorld({**config, "map_seed": map_seed})
        policy = LRAStarPolicy(seed=args.seed)
        done = []
        for k in range(args.episodes):
            counter = CornerCounter()
            start = time.perf_counter()
            metrics, _ = run_episode(
                world, policy, args.seed + k, counter if count_corners else None
            )
            record = {
                **extra,
                "map": world.grid_map.name,
                "map_seed": map_seed,
                "seed": args.seed + k,
                "success_rate": metrics["success_rate"],
                "seconds": time.perf_counter() - start,
                "steps": metrics["episode_length"],
                **dict(zip(CORNER_KEYS, counter.counts.tolist(), strict=True)),
            }
            done.append(record)
            if out is not None:
                out.write(json.dumps(record) + "\n")
                out.flush()
        print(f"{done[0]['map']:<30} {describe(done)}  load {load()}", flush=True)
        rows += done
    return rows


def per_episode(rows: list[dict[str, Any]], key: str) -> float:
    return statistics.mean(r[key] for r in rows)


def run_corners(args: argparse.Namespace, out: Any) -> None:
    def describe(done: list[dict[str, Any]]) -> str:
        return (
            f"{done[0]['diagonal_corners']:<7} success {mean_ci([r['success_rate'] for r in done])}"
            f"  per episode: agent cuts {per_episode(done, 'agent_cuts'):.2f}"
            f" (squeezes {per_episode(done, 'agent_squeezes'):.3f}),"
            f" obstacle cuts {per_episode(done, 'obstacle_cuts'):.2f}"
            f" (squeezes {per_episode(done, 'obstacle_squeezes'):.3f})"
        )

    by_rule = {
        rule: play({"scenario": "crowded_1", "diagonal_corners": rule}, args,
                   {"diagonal_corners": rule}, out, describe, count_corners=True)
        for rule in ("cut", "forbid")
    }  # fmt: skip
    print(f"\nover {len(by_rule['cut'])} episodes per rule (load {load()}):")
    for rule, rows in by_rule.items():
        total = {k: sum(r[k] for r in rows) for k in CORNER_KEYS}
        print(
            f"{rule:<7} success {mean_ci([r['success_rate'] for r in rows])}; totals {total};"
            f" agent cuts per episode {mean_ci([r['agent_cuts'] for r in rows])},"
            f" obstacle cuts per episode {mean_ci([r['obstacle_cuts'] for r in rows])};"
            f" {statistics.median(r['seconds'] for r in rows):.3f} s per episode (median)"
        )
    diff = [
        f["success_rate"] - c["success_rate"]
        for c, f in zip(by_rule["cut"], by_rule["forbid"], strict=True)
    ]
    print(f"forbid - cut, paired over the same episodes: {mean_ci(diff)}")


def run_families(args: argparse.Namespace, out: Any) -> None:
    for name in args.families:
        config = {**TEAM, **FAMILIES[name]}
        if name == "maze" and args.loop_fraction is not None:
            config["maze_loop_fraction"] = args.loop_fraction
        config["diagonal_corners"] = args.diagonal_corners

        def describe(done: list[dict[str, Any]]) -> str:
            return f"success {mean_ci([r['success_rate'] for r in done])}"

        rows = play(config, args, {"family": name}, out, describe, count_corners=False)
        print(
            f"{name:<7} {len(rows)} episodes: LRA* success {mean_ci([r['success_rate'] for r in rows])},"
            f" {statistics.median(r['seconds'] for r in rows):.3f} s per episode (median),"
            f" {statistics.median(r['steps'] for r in rows):.0f} steps (median), load {load()}",
            flush=True,
        )


def run_generate(args: argparse.Namespace) -> None:
    for name in ("warehouse", "random", "empty", "maze", "rooms"):
        times = []
        for seed in range(args.repeats):
            start = time.perf_counter()
            generate_map(name, args.side, args.side, 0.26, seed)
            times.append(time.perf_counter() - start)
        print(
            f"{name:<10} {args.side} x {args.side}: median {1000 * statistics.median(times):.2f} ms,"
            f" max {1000 * max(times):.2f} ms over {args.repeats} seeds, load {load()}"
        )


def main() -> None:
    """Parses the command line and runs one part."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("part", choices=("corners", "families", "generate"))
    parser.add_argument("--map-seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    parser.add_argument("--episodes", type=int, default=None, help="per map (100 / 50)")
    parser.add_argument("--seed", type=int, default=50000, help="seed of episode 0")
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    parser.add_argument("--loop-fraction", type=float, default=None, help="maze_loop_fraction")
    parser.add_argument("--diagonal-corners", choices=("cut", "forbid"), default="cut")
    parser.add_argument("--side", type=int, default=65)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--json", default=None, help="write one JSON line per episode here")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load average before: {load()}", flush=True)
    if args.part == "generate":
        run_generate(args)
        return
    args.episodes = args.episodes or (100 if args.part == "corners" else 50)
    out = open(args.json, "w") if args.json else None  # noqa: SIM115
    try:
        (run_corners if args.part == "corners" else run_families)(args, out)
    finally:
        if out is not None:
            out.close()


if __name__ == "__main__":
    main()
