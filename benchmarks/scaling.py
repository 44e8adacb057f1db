"""Sampling scaling through RLlib's EnvRunners: ABMapper on crowded_3, 0-2 runners x 1-8 envs.

    python benchmarks/scaling.py [--runners 0 1 2] [--envs 1 4 8] [--repeats 3] [--batch 512]
        [--scenario crowded_3] [--address auto]

For each number of EnvRunners and envs per runner it builds ABMapper (the settings of
`train_throughput.abmapper_config`), samples `--batch` env steps once as a warm-up, then
`--repeats` times, each through `synchronous_parallel_sample`, the call PPO's training step makes
on a cluster, and prints the median agent-steps/s (agents x env steps) and its ratio to the
0-runner case (sampling in the driver) with as many envs. With 0 runners the driver's EnvRunner
samples; with N, N remote EnvRunner actors do, one CPU each, and the driver waits. On a 2-core
machine the runners compete with each other and with everything else, so expect little gain; on
a cluster (`--address`, the plugin shipped as in `abmapper train --address`) the same code path
spreads the runners over its nodes.
"""

from __future__ import annotations

import argparse
import os
import statistics

import ray
import torch
from train_throughput import abmapper_config, sample_rates

import rllib_abmapper
from rllib_abmapper.cluster import plugin_runtime_env
from rllib_abmapper.env.config import make_env_config


def median_rate(
    scenario: str, runners: int, envs: int, repeats: int, batch: int
) -> tuple[float, float, float]:
    """(median, min, max) sampling agent-steps/s of one setting, after one warm-up call."""
    config = abmapper_config(scenario, runners, batch, "mlp", epochs=1, envs=envs)
    agents = make_env_config({"scenario": scenario}).num_agents
    algo = config.build_algo()
    try:
        sample_rates(algo, agents, 1, batch)  # warm-up: env resets, first forward passes
        rates = sample_rates(algo, agents, repeats, batch)
    finally:
        algo.stop()
    return statistics.median(rates), min(rates), max(rates)


def main() -> None:
    """Runs the grid and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="crowded_3")
    parser.add_argument("--runners", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--envs", nargs="+", type=int, default=[1, 4, 8])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=512, help="env steps per sampling call")
    parser.add_argument("--address", help="join this Ray cluster instead of starting one")
    args = parser.parse_args()

    torch.set_num_threads(1)
    if args.address:
        ray.init(address=args.address, runtime_env=plugin_runtime_env(), log_to_driver=False)
    else:
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    print(
        f"{args.scenario}, {args.batch} env steps per call, median of {args.repeats} calls; "
        f"{ray.cluster_resources().get('CPU', 0):g} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}",
        flush=True,
    )
    print(f"{'runners':>7} {'envs/runner':>11} {'agent-steps/s':>14} {'range':>19} {'ratio':>6}")
    baseline: dict[int, float] = {}
    for runners in args.runners:
        for envs in args.envs:
            median, low, high = median_rate(args.scenario, runners, envs, args.repeats, args.batch)
            if runners == 0:
                baseline[envs] = median
            ratio = f"{median / baseline[envs]:.2f}" if envs in baseline else "-"
            print(
                f"{runners:>7} {envs:>11} {median:>14,.0f} {f'{low:,.0f}-{high:,.0f}':>19} "
                f"{ratio:>6}",
                flush=True,
            )
    print(f"load average after: {os.getloadavg()[0]:.2f}; ratio: to 0 runners, same envs/runner")
    ray.shutdown()


if __name__ == "__main__":
    main()
