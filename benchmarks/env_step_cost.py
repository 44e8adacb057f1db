"""Cost of the world's step (observations included) on a learned-like action stream, two checkouts.

    python benchmarks/env_step_cost.py [--checkouts /work/main .] [--cases crowded_1 ...]
        [--episodes 8] [--repeats 5] [--profile CASE]

The action stream is LRA*'s (the actions a trained policy roughly takes; random actions end
episodes early on collisions and time-outs and skew the profile). It is recorded once per
episode and replayed, so the timing holds the world's `reset` and `step` alone, not LRA*; a
checkout whose step differs would diverge from the recording, which the replay checks (the
agents' cells after the last step).

Each timing runs in a fresh process whose `PYTHONPATH` puts one checkout first; the checkouts
alternate, repeat after repeat, so both see the same load. Reports agent-steps (agents x env
steps, finished agents included: the world builds their observations too) per CPU second of
that process, the median over `--repeats`, the ratio to the first checkout, and the load
average. `--profile CASE` prints instead where one checkout's step spends its CPU time (run it
with `PYTHONPATH=CHECKOUT` for another checkout).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

CASES: dict[str, dict[str, Any]] = {
    "crowded_1": {"scenario": "crowded_1"},
    "quick_start": {
        "scenario": "crowded_1",
        "agent_conflicts": "yield",
        "route_planning": "around_finished",
    },
    "crowded_3": {"scenario": "crowded_3"},
}


def record(config: dict[str, Any], episodes: int) -> list[Any]:
    """Per episode: its seed, LRA*'s `(T, N)` actions and the agents' final cells."""
    import numpy as np

    from rllib_abmapper.env.grid_world import GridWorld
    from rllib_abmapper.policies.lra_star import LRAStarPolicy

    world = GridWorld(config)
    out = []
    for k in range(episodes):
        seed = 1000 + k
        world.reset(seed=seed)
        policy = LRAStarPolicy(seed=seed)
        actions = []
        while not world.episode_over:
            actions.append(policy.act(world))
            world.step(actions[-1])
        out.append((seed, np.array(actions), world.cells.copy()))
    return out


def replay(config: dict[str, Any], recorded: list[Any]) -> tuple[int, float, float]:
    """Agent-steps, wall and CPU seconds of replaying `recorded` (checks the final cells)."""
    import numpy as np

    from rllib_abmapper.env.grid_world import GridWorld

    world = GridWorld(config)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for seed, actions, final in recorded:
        world.reset(seed=seed)
        for a in actions:
            world.step(a)
        steps += actions.shape[0] * actions.shape[1]
        if not np.array_equal(world.cells, final):
            raise SystemExit("replay diverged: this checkout's step differs from the recording")
    return steps, time.perf_counter() - start, time.process_time() - cpu


def child(case: str, episodes: int) -> None:
    """One timing in this process: record (untimed), warm up, replay; prints a JSON line."""
    import torch

    torch.set_num_threads(1)
    config = CASES[case]
    recorded = record(config, episodes)
    replay(config, recorded[:1])  # warm-up: distance fields, allocator
    steps, wall, cpu = replay(config, recorded)
    print(json.dumps({"steps": steps, "wall": wall, "cpu": cpu}))


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def run_child(checkout: str, case: str, episodes: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(Path(checkout).resolve())}
    cmd = [sys.executable, __file__, "--child", case, "--episodes", str(episodes)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


#: The functions `--profile` times (inclusive CPU time): the step, its rules and the observations.
PROFILED = {
    "rllib_abmapper.env.grid_world:GridWorld": (
        "step",
        "reset",
        "_check_actions",
        "_observe",
        "_update_path",
        "_off_route",
        "_shield",
        "_sample_tasks",
    ),
    "rllib_abmapper.env.dynamic_obstacles:DynamicObstacles": (
        "step",
        "_local_repair",
        "_draw_goals",
        "reset",
    ),
    "rllib_abmapper.env.observations:ObservationBuilder": ("build", "_remove_own_trail"),
    "rllib_abmapper.env.agent_routes:AgentRoutes": ("update",),
}


def cpu_timed(fn: Any, key: str, spent: dict[str, float], calls: dict[str, int]) -> Any:
    """`fn` adding its CPU seconds to `spent[key]` and its calls to `calls[key]`."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[key] = spent.get(key, 0.0) + time.process_time() - start
            calls[key] = calls.get(key, 0) + 1

    return wrapper


def profile(case: str, episodes: int, repeats: int) -> None:
    """CPU microseconds per env step in each `PROFILED` function (inclusive), best of `repeats`.

    Each function is wrapped with a CPU-time counter (about 1 us per call of overhead, so
    the shares of small functions read slightly high); the repeat with the least CPU time is
    shown, the one least disturbed by other processes.
    """
    import importlib

    import torch

    torch.set_num_threads(1)
    spent: dict[str, float] = {}
    calls: dict[str, int] = {}

    for where, names in PROFILED.items():
        module, cls_name = where.split(":")
        cls = getattr(importlib.import_module(module), cls_name)
        for name in names:
            key = f"{cls_name}.{name}"
            setattr(cls, name, cpu_timed(getattr(cls, name), key, spent, calls))
    config = CASES[case]
    recorded = record(config, episodes)
    best = None
    for _ in range(repeats):
        spent.clear()
        calls.clear()
        steps, _, cpu = replay(config, recorded)
        if best is None or cpu < best[1]:
            best = (steps, cpu, dict(spent), dict(calls))
    steps, cpu, spent, calls = best
    n = calls["GridWorld.step"]
    print(
        f"{case}: {n} env steps, {calls['GridWorld.reset']} resets, {steps:,} agent-steps in "
        f"{cpu:.3f} CPU s ({steps / cpu:,.0f}/s), {load()}; CPU us per env step (inclusive):"
    )
    for key, value in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"  {key:<36}{value / n * 1e6:>8.1f}   ({calls[key]} calls)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkouts", nargs="+", default=["/work/main", "."])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", choices=list(CASES))
    parser.add_argument("--child", choices=list(CASES), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.episodes)
        return
    if args.profile:
        profile(args.profile, args.episodes, args.repeats)
        return
    print(f"checkouts: {', '.join(args.checkouts)}; {args.episodes} episodes per timing")
    for case in args.cases:
        print(f"{case}: {load()}", flush=True)
        rates: dict[str, list[float]] = {c: [] for c in args.checkouts}
        for _ in range(args.repeats):
            for c in args.checkouts:
                r = run_child(c, case, args.episodes)
                rates[c].append(r["steps"] / r["cpu"])
        base = statistics.median(rates[args.checkouts[0]])
        for c, values in rates.items():
            med = statistics.median(values)
            each = ", ".join(f"{v:,.0f}" for v in values)
            print(f"  {c:<24}{med:>12,.0f} agent-steps/CPU s{med / base:>7.2f}x   ({each})")
        print(f"  after: {load()}", flush=True)


if __name__ == "__main__":
    main()
