"""Env agent-steps per second of `TeamMAPFEnv` with team sizes drawn per episode vs a fixed size.

    python benchmarks/sampled_sizes.py [--repeats 7] [--seconds 3] [--low 20 --high 50] [--clock cpu]

Side by side in one process, episodes interleaved (fixed, sampled, fixed, ...: about 0.1 s each,
so load changes hit both alike): crowded I (25 x 31 warehouse, 30 obstacles) with `num_agents`
fixed at the mean of the range, and with `episode_sampling: {num_agents: {range: [low, high]}}`
(the team padded to `high` rows). One agent-step is one real robot of one env step (padding rows
not counted), observations, padding and random actions included: what an EnvRunner pays. A
second pair draws the family (warehouse, maze, rooms) and map seed 0-9 in both envs, sizes only
in the second. Prints medians over repeats and ratios to the fixed size: of the medians;
`paired`, the median of each repeat's ratio (over the same interleaved seconds, which a load that
changes between repeats disturbs less); `pooled`, all repeats' agent-steps over all their
seconds, where the drawn team sizes average out. Then the mean agents per env step, the cost of
building one world per family (on a new map: distance tables built; on a known map: shared), and
the load. `--clock cpu` (the default) times this process's CPU seconds, which other processes on
a busy machine disturb far less than the wall clock (`wall`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from rllib_abmapper.env.episode_sampling import check_episode_sampling
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.team_form import TEAM_ID

#: The clock of every figure: this process's CPU time, or the wall clock (`--clock`).
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCKS["cpu"]


def episode(env: TeamMAPFEnv, rng: np.random.Generator) -> tuple[int, int, float]:
    """`(real agent-steps, env steps, seconds)` of one episode with random actions."""
    steps = env_steps = 0
    start = clock()
    size, actions = env.team_size, env.world.num_actions
    env.reset(seed=int(rng.integers(1 << 31)))
    over = False
    while not over:
        out = env.step({TEAM_ID: rng.integers(0, actions, size)})
        over = out[2]["__all__"] or out[3]["__all__"]
        steps += env.world.num_agents
        env_steps += 1
    return steps, env_steps, clock() - start


def measure(envs: list[TeamMAPFEnv], seconds: float, rng: np.random.Generator) -> np.ndarray:
    """`(E, 3)` real agent-steps, env steps and seconds of each env, episodes taken in turn.

    One episode of each env in turn (about 0.1 s each) until each has run about `seconds`: a
    load that changes over seconds slows them alike, so their ratio holds where rates do not.
    """
    totals = np.zeros((len(envs), 3))
    while totals[:, 2].min() < seconds:
        for i, env in enumerate(envs):
            totals[i] += episode(env, rng)
    return totals


def build_ms(config: dict, seeds: range) -> float:
    """Median milliseconds to build one world (distance tables included) over `seeds`."""
    times = []
    for seed in seeds:
        start = clock()
        GridWorld({**config, "map_seed": seed})
        times.append(clock() - start)
    return statistics.median(times) * 1e3


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--low", type=int, default=20)
    parser.add_argument("--high", type=int, default=50)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu")
    args = parser.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    mean = (args.low + args.high) // 2
    base = {"scenario": "crowded_1", "seed": 0}
    sizes = {"num_agents": {"range": [args.low, args.high]}}
    maps = {"map_generator": ["warehouse", "maze", "rooms"], "map_seed": {"range": [0, 9]}}
    # Pairs: (reference, sampled sizes); the second pair draws the map too, in both envs.
    pairs = {
        "warehouse map seed 0": ({**base, "num_agents": mean}, {**base, "episode_sampling": sizes}),
        "3 families x 10 seeds": (
            {**base, "num_agents": mean, "episode_sampling": maps},
            {**base, "episode_sampling": {**sizes, **maps}},
        ),
    }
    envs = {}
    for label, (fixed_cfg, sampled_cfg) in pairs.items():
        # Steady state of a training run: every drawn map's distance tables exist (built once a
        # process, 40-75 ms a map, the last table).
        check_episode_sampling(sampled_cfg)
        envs[f"{label}: {mean} agents"] = TeamMAPFEnv(fixed_cfg)
        envs[f"{label}: {args.low}-{args.high}"] = TeamMAPFEnv(sampled_cfg)
    print(f"{os.cpu_count()} cores; {args.clock} clock; load average before: {load()}")
    rng = np.random.default_rng(0)
    measure(list(envs.values()), 0.5, rng)  # warm-up: caches, the sampled envs' worlds
    rates: dict[str, list[tuple[float, float]]] = {name: [] for name in envs}
    pooled = dict.fromkeys(envs, np.zeros(3))
    names = list(envs)
    for _ in range(args.repeats):
        for pair in (names[:2], names[2:]):
            measured = measure([envs[n] for n in pair], args.seconds, rng)
            for name, (steps, env_steps, t) in zip(pair, measured, strict=True):
                rates[name].append((steps / t, env_steps / t))
                pooled[name] = pooled[name] + (steps, env_steps, t)
    # Agent-steps per env step: the step-weighted mean team size (a sampled run's differs from
    # the mean of the range where episode lengths differ by size).
    print(
        f"{'env':<34}{'agent-steps/s':>14}{'range':>18}{'vs fixed':>9}{'paired':>8}"
        f"{'pooled':>8}{'env steps/s':>12}{'vs fixed':>9}{'agents/step':>12}"
    )
    for i, name in enumerate(names):
        agents = [a for a, _ in rates[name]]
        med, med_env = statistics.median(agents), statistics.median(e for _, e in rates[name])
        ref = rates[names[i - i % 2]]  # the pair's fixed-size env
        fixed, fixed_env = (
            statistics.median(a for a, _ in ref),
            statistics.median(e for _, e in ref),
        )
        spread = f"{min(agents):,.0f} - {max(agents):,.0f}"
        paired = statistics.median(a / f for a, (f, _) in zip(agents, ref, strict=True))
        # Every repeat's steps over every repeat's seconds: the drawn team sizes average out
        # (a 1 s repeat's mean size, hence its rate, moves by several percent).
        total, ref_total = pooled[name], pooled[names[i - i % 2]]
        ratio = (total[0] / total[2]) / (ref_total[0] / ref_total[2])
        print(
            f"{name:<34}{med:>14,.0f}{spread:>18}{med / fixed:>9.3f}{paired:>8.3f}{ratio:>8.3f}"
            f"{med_env:>12,.0f}{med_env / fixed_env:>9.3f}{total[0] / total[1]:>12.1f}"
        )
    print(f"one world built, {args.high} agents, median over 10 map seeds (ms):")
    print(f"  {'family':<10}{'new map':>10}{'known map':>11}")
    for family in ("warehouse", "maze", "rooms"):
        cfg = {**base, "num_agents": args.high, "map_generator": family}
        new = build_ms(cfg, range(1000, 1010))  # seeds no env above drew: tables built
        known = build_ms({**cfg, "num_agents": args.low}, range(1000, 1010))  # tables shared
        print(f"  {family:<10}{new:>10.1f}{known:>11.1f}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
