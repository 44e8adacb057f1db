"""Training throughput through RLlib: ABMapper on the team env vs stock PPO on the per-agent env.

    python benchmarks/train_throughput.py [--scenarios crowded_1 crowded_3] [--runners 0 1]
        [--iterations 3] [--encoders mlp light paper] [--epochs 1] [--envs-per-runner 4]

For each scenario and number of EnvRunners it builds the algorithm, runs one warm-up iteration,
then times `--iterations` iterations, and reports agent-steps per second (agents x env steps) of
sampling alone and of whole `train()` iterations (sampling + learning), median over iterations.
Sampling is timed separately with the same call PPO's `training_step` makes
(`synchronous_parallel_sample`), since RLlib's own timers are EMA-smoothed and lag in short runs. Stock PPO runs in the same process,
same batch, with one RLlib agent per robot and flattened observations (RLlib's default MLP).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample

import rllib_abmapper
from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.env.config import make_env_config


def _shared(config, runners: int, envs: int):
    return (
        config.env_runners(
            num_env_runners=runners,
            num_envs_per_env_runner=envs,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0)
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


def abmapper_config(
    scenario: str, runners: int, batch: int, encoder: str, epochs: int, envs: int
) -> ABMapperConfig:
    """ABMapper with its defaults except the batch, epochs and the encoder."""
    cfg = ABMapperConfig().environment(env_config={"scenario": scenario, "rewards": {"scale": 0.1}})
    cfg = _shared(cfg, runners, envs)
    return cfg.training(
        train_batch_size_per_learner=batch, minibatch_size=max(16, batch // 4), num_epochs=epochs
    ).rl_module(model_config={"encoder": encoder, "critic_encoder": encoder})


def stock_ppo_config(scenario: str, runners: int, batch: int, epochs: int, envs: int) -> PPOConfig:
    """RLlib's PPO, one agent id per robot, one shared policy, default MLP on flat observations."""
    n = make_env_config({"scenario": scenario}).num_agents
    cfg = PPOConfig().environment(
        "abmapper_per_agent",
        env_config={"scenario": scenario, "flatten_observations": True, "rewards": {"scale": 0.1}},
    )
    cfg = _shared(cfg, runners, envs)
    return cfg.multi_agent(
        policies={"shared"},
        policy_mapping_fn=lambda agent_id, *args, **kwargs: "shared",
        count_steps_by="agent_steps",
    ).training(
        train_batch_size_per_learner=batch * n,
        minibatch_size=max(16, batch * n // 4),
        num_epochs=epochs,
    )


def sample_rates(algo, agents: int, repeats: int, batch: int) -> list[float]:
    """Agent-steps/s of `repeats` sampling calls of `batch` env steps over all EnvRunners."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        episodes, _ = synchronous_parallel_sample(
            worker_set=algo.env_runner_group,
            max_env_steps=batch,
            sample_timeout_s=600,
            _uses_new_env_runners=True,
            _return_metrics=True,
        )
        seconds = time.perf_counter() - start
        steps = sum(e.env_steps() for e in episodes)
        rates.append(steps * agents / seconds)
    return rates


def measure(config, agents: int, iterations: int, batch: int) -> tuple[float, float]:
    """Median (sampling, whole-iteration) agent-steps/s over `iterations` timed iterations."""
    algo = config.build_algo()
    try:
        iteration_rates = []
        for i in range(iterations + 1):
            start = time.perf_counter()
            algo.train()
            if i:  # the first is a warm-up
                iteration_rates.append(batch * agents / (time.perf_counter() - start))
        sampling = sample_rates(algo, agents, iterations, batch)
        return statistics.median(sampling), statistics.median(iteration_rates)
    finally:
        algo.stop()


def main() -> None:
    """Runs the matrix and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowded_1", "crowded_3"])
    parser.add_argument("--runners", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--encoders", nargs="+", default=["mlp", "light"])
    parser.add_argument("--epochs", type=int, default=1, help="passes over each batch")
    parser.add_argument("--envs-per-runner", type=int, default=4)
    parser.add_argument("--batch", type=int, default=512, help="env steps per iteration")
    parser.add_argument("--no-stock", action="store_true", help="skip the stock PPO baseline")
    args = parser.parse_args()

    torch.set_num_threads(1)
    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    print(
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}, batch {args.batch} env "
        f"steps, {args.epochs} epoch(s), {args.envs_per_runner} envs per runner"
    )
    print(f"{'scenario':<12}{'runners':>8}  {'algorithm':<24}{'sampling':>12}{'iteration':>12}")
    for scenario in args.scenarios:
        agents = make_env_config({"scenario": scenario}).num_agents
        for runners in args.runners:
            rows = [
                (
                    f"ABMapper ({enc})",
                    abmapper_config(
                        scenario, runners, args.batch, enc, args.epochs, args.envs_per_runner
                    ),
                )
                for enc in args.encoders
            ]
            if not args.no_stock:
                rows.append(
                    (
                        "stock PPO, per-agent",
                        stock_ppo_config(
                            scenario, runners, args.batch, args.epochs, args.envs_per_runner
                        ),
                    )
                )
            for name, cfg in rows:
                sample, whole = measure(cfg, agents, args.iterations, args.batch)
                print(
                    f"{scenario:<12}{runners:>8}  {name:<24}{sample:>12,.0f}{whole:>12,.0f}",
                    flush=True,
                )
    print(
        f"load average after: {os.getloadavg()[0]:.2f}  (agent-steps/s, median of "
        f"{args.iterations} iterations after one warm-up)"
    )
    ray.shutdown()


if __name__ == "__main__":
    main()
