"""Held-out success of a checkpoint's actor in bf16 against fp32, on the same episodes.

    python benchmarks/eval_precision.py CHECKPOINT tuned_examples/abmapper/crowded_1.yaml
        [--episodes 100] [--map-seeds 100 101 102 103 104] [--seed 50000] [--batch-size 48]

Plays the checkpoint (sampled actions, as `final_evaluation` does) with `--precision fp32` and
`bf16` on each held-out map (`map_seed`), episode seeds `seed, seed + 1, ...`, the YAML's
env_config without its training-only keys. Prints each precision's success rate (mean +- 95%
interval over episodes), the paired difference bf16 - fp32 over the shared episodes, how many
episodes differ at all, and the share of live agents' actions that differ at the first step of
every episode (the same observation for both: later steps diverge with the episode), with the
agent-steps per wall second of each and the load.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch
import yaml

from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.final_evaluation import TRAINING_ONLY
from rllib_abmapper.policies.checkpoint import CheckpointPolicy
from rllib_abmapper.policies.precision import PRECISIONS


def interval(x: np.ndarray) -> str:
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return f"{100 * x.mean():.2f}% +- {100 * half:.2f}"


def first_step_differences(env_config: dict, policies: dict, seeds: list[int]) -> tuple[int, int]:
    """(differing, total) live agents' actions at each episode's first step, bf16 vs fp32."""
    differ = total = 0
    for seed in seeds:
        world = GridWorld(env_config)
        world.reset(seed=seed)
        acts = {
            p: policy.act_batch([world], [policy.episode_state(seed)])[0]
            for p, policy in policies.items()
        }
        live = world.status == ACTIVE
        differ += int((acts["fp32"][live] != acts["bf16"][live]).sum())
        total += int(live.sum())
    return differ, total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("yaml", help="the tuned YAML whose env_config is evaluated")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--map-seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    parser.add_argument("--seed", type=int, default=50000)
    parser.add_argument("--batch-size", type=int, default=48)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with open(args.yaml) as f:
        experiment = next(iter(yaml.safe_load(f).values()))
    base = {k: v for k, v in experiment["config"]["env_config"].items() if k not in TRAINING_ONLY}
    policies = {
        p: CheckpointPolicy(args.checkpoint, seed=args.seed, precision=p) for p in PRECISIONS
    }
    success: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    episodes: dict[str, list[dict]] = {p: [] for p in PRECISIONS}
    rate: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    differ = total = 0
    print(f"{args.checkpoint}: {base}, {load()}")
    for map_seed in args.map_seeds:
        env_config = {**base, "map_seed": map_seed}
        for p, policy in policies.items():
            report = evaluate(
                env_config, policy, args.episodes, args.seed, batch_size=args.batch_size
            )
            success[p] += [e["success_rate"] for e in report.episodes]
            episodes[p] += report.episodes
            rate[p].append(report.agent_steps / report.seconds)
        seeds = list(range(args.seed, args.seed + args.episodes))
        d, t = first_step_differences(env_config, policies, seeds)
        differ, total = differ + d, total + t
        print(
            f"  map {map_seed}: "
            + ", ".join(
                f"{p} {interval(np.array(success[p][-args.episodes :]))}" for p in PRECISIONS
            )
            + f", {load()}",
            flush=True,
        )
    fp32, bf16 = np.array(success["fp32"]), np.array(success["bf16"])
    same = sum(a == b for a, b in zip(episodes["fp32"], episodes["bf16"], strict=True))
    print(f"success over {len(fp32)} episodes: fp32 {interval(fp32)}, bf16 {interval(bf16)}")
    print(f"paired bf16 - fp32: {interval(bf16 - fp32)} points")
    print(f"episodes identical in every metric: {same} of {len(fp32)}")
    print(f"first-step actions that differ: {differ} of {total} live agents ({differ / total:.4%})")
    print(
        "agent-steps per wall s (median over maps): "
        + ", ".join(f"{p} {np.median(rate[p]):,.0f}" for p in PRECISIONS)
        + f"; {load()}"
    )


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
