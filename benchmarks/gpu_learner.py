"""The Learner on a GPU: updates/s and robot-steps/s of the tuned YAMLs, per scenario.

    python benchmarks/gpu_learner.py [--scenarios crowded_1 crowded_2 crowded_3 non_crowded]
        [--iterations 3] [--method abmapper] [--cpu]

Each scenario's tuned YAML (`tuned_examples/<method>/<scenario>.yaml`) is built as
`abmapper train` would build it, with `num_gpus_per_learner: 1` (the local Learner on the GPU;
`--cpu` keeps it on the CPU, for the baseline on the same machine), one warm-up iteration, then
`--iterations` timed ones. Reported, medians over the timed iterations: robot-steps/s of whole
iterations (team size x env steps / wall time), and the Learner's updates/s (minibatch gradient
steps per iteration, `num_epochs x ceil(batch / minibatch)`, over RLlib's
`timers/learner_update_timer` of the iteration). The device, its name and the load average
are printed. Without a GPU and without `--cpu` it says so and exits 1.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import ray
import torch
from ray.tune.registry import get_trainable_cls

import rllib_abmapper
from rllib_abmapper import tuned_yaml
from rllib_abmapper.env.config import make_env_config

ROOT = Path(__file__).resolve().parents[1]


def build(method: str, scenario: str, gpu: bool):
    """The algorithm of `tuned_examples/<method>/<scenario>.yaml` with its Learner on the GPU."""
    exp = tuned_yaml.load_experiments(str(ROOT / "tuned_examples" / method / f"{scenario}.yaml"))[0]
    space = tuned_yaml.build_param_space(exp)
    config = get_trainable_cls(exp.run).get_default_config().update_from_dict(space)
    config = config.learners(num_learners=0, num_gpus_per_learner=1 if gpu else 0)
    return config.build_algo(), config


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--scenarios", nargs="+", default=["crowded_1", "crowded_2", "crowded_3", "non_crowded"]
    )
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--method", default="abmapper")
    parser.add_argument("--cpu", action="store_true", help="keep the Learner on the CPU")
    args = parser.parse_args()
    gpu = not args.cpu
    if gpu and not torch.cuda.is_available():
        print("gpu_learner: no CUDA device here; run it where one is, or pass --cpu")
        return 1
    torch.set_num_threads(1)
    device = torch.cuda.get_device_name(0) if gpu else "CPU"
    ray.init(
        address="local",
        num_cpus=os.cpu_count(),
        num_gpus=1 if gpu else 0,
        include_dashboard=False,
        log_to_driver=False,
    )
    rllib_abmapper.register()
    print(f"learner on {device}; {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    print(f"{'scenario':<12}{'robots':>7}{'updates/s':>11}{'robot-steps/s':>15}  per iteration")
    for scenario in args.scenarios:
        algo, config = build(args.method, scenario, gpu)
        robots = make_env_config(config.env_config).num_agents
        batch = config.train_batch_size_per_learner
        updates = config.num_epochs * math.ceil(batch / config.minibatch_size)
        try:
            # Warm-up: CUDA context, kernels, allocator.
            last = algo.train()["num_env_steps_sampled_lifetime"]
            steps_rates, update_rates = [], []
            for _ in range(args.iterations):
                start = time.perf_counter()
                result = algo.train()
                wall = time.perf_counter() - start
                sampled, last = (
                    result["num_env_steps_sampled_lifetime"] - last,
                    result["num_env_steps_sampled_lifetime"],
                )
                steps_rates.append(sampled * robots / wall)
                update_rates.append(updates / result["timers"]["learner_update_timer"])
        finally:
            algo.stop()
        print(
            f"{scenario:<12}{robots:>7}{statistics.median(update_rates):>11.1f}"
            f"{statistics.median(steps_rates):>15,.0f}  {updates} updates of {config.minibatch_size}"
            f" rows, {batch} env steps",
            flush=True,
        )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
