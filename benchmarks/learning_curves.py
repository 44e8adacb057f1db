"""Learning curves with the learner's terms, iteration by iteration, for one tuned YAML.

    python benchmarks/learning_curves.py tuned_examples/mapper/debug_tiny.yaml --iterations 16 \
        [--set lr=1e-3 --set model_config.encoder=mlp] [--seed 1]

Builds the YAML's algorithm in this process (EnvRunner and Learner local, no Tune) and prints one
row per iteration: env steps, success and collision rate over the last 100 episodes, the policy's
entropy, the mean probability of staying (action 0), the policy loss, the value / critic loss and
how many agents the evolutionary step replaced (Mapper, Mapper + attention). A diagnosis tool for
baselines that do not leave random play (docs/results.md, issue 15); it times nothing but the
whole run, printed with the load.
"""

from __future__ import annotations

import argparse
import os
import time

import ray
import torch
import yaml

import rllib_abmapper  # noqa: F401 (registers the algorithms and envs)
from rllib_abmapper.tuned_yaml.algorithm_config import resolve_trainable

COLUMNS = ("entropy", "stay_prob", "policy_loss", "vf_loss", "critic_loss")


def _set(config: dict, dotted: str, raw: str) -> None:
    *path, last = dotted.split(".")
    for key in path:
        config = config.setdefault(key, {})
    config[last] = yaml.safe_load(raw)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("yaml")
    parser.add_argument("--iterations", type=int, default=16)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with open(args.yaml) as f:
        (exp,) = yaml.safe_load(f).values()
    config = dict(exp["config"])
    for item in args.set:
        key, _, value = item.partition("=")
        _set(config, key, value)
    if args.seed is not None:
        config["seed"] = args.seed
    algo_cls = resolve_trainable(exp["run"])
    model_config = config.pop("model_config", {})
    cfg = (
        algo_cls.get_default_config()
        .update_from_dict(config)
        .environment(exp["env"])
        .rl_module(model_config=model_config)
    )
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    algo = cfg.build_algo()
    print(f"# {args.yaml} {' '.join(args.set)} seed={config.get('seed')} load={os.getloadavg()}")
    print("| it | env steps | success | collision | " + " | ".join(COLUMNS) + " | replaced |")
    print("|---" * (len(COLUMNS) + 5) + "|")
    start = time.perf_counter()
    try:
        for it in range(1, args.iterations + 1):
            result = algo.train()
            env = result["env_runners"]
            learner = result["learners"]["team"]
            terms = [learner.get(k) for k in COLUMNS]
            cells = ["-" if v is None else f"{float(v):.3f}" for v in terms]
            replaced = result["learners"].get("evolution_replaced_agents", "-")
            print(
                f"| {it} | {result['num_env_steps_sampled_lifetime']} | "
                f"{env.get('success_rate', float('nan')):.3f} | "
                f"{env.get('collision_rate', float('nan')):.3f} | "
                + " | ".join(cells)
                + f" | {replaced} |",
                flush=True,
            )
    finally:
        algo.stop()
    print(f"# {time.perf_counter() - start:.0f} s, load {os.getloadavg()}")


if __name__ == "__main__":
    main()
