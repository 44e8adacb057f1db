"""Evaluation rate of a learned policy in two checkouts of the package, side by side.

    python benchmarks/eval_checkouts.py crowded_1=CKPT1 crowded_3=CKPT3
        [--env-yaml crowded_1=tuned_examples/abmapper/crowded_1.yaml] [--checkouts /work/main .]
        [--episodes 32] [--batch 16] [--repeats 3]

For each scenario, repeat and checkout (alternating, so both see the same load), one fresh
process whose `PYTHONPATH` puts that checkout first times one loop of `eval_throughput.py`:

* `one-world`: the loop `evaluate` ran before batching (one world, one forward per step);
* `batched B`: `evaluate(..., batch_size=B)`, one forward per step for B worlds;
* `env only B`: the batched loop with uniformly random actions (the env's share).

The episodes are the same in every row (seeds 0, 1, ...). Reports agent-steps (active agents x
env steps) per wall second and per CPU second of the timed process, the median over the repeats,
the ratio to the first checkout's one-world loop, and the load average. The env config is the
scenario preset, or the `env_config` of a tuned YAML (`--env-yaml`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml


def env_config_of(scenario: str, yaml_path: str | None) -> dict[str, Any]:
    """The scenario preset, or the `env_config` of the one experiment in a tuned YAML."""
    if yaml_path is None:
        return {"scenario": scenario}
    with open(yaml_path) as f:
        (experiment,) = yaml.safe_load(f).values()
    return dict(experiment["config"]["env_config"])


def child(mode: str, checkpoint: str, env_config: dict[str, Any], episodes: int) -> None:
    """Times one loop in this process; prints a JSON line (agent-steps per wall and CPU s)."""
    import torch

    torch.set_num_threads(1)
    sys.path.insert(0, str(Path(__file__).parent))
    from eval_throughput import batched_rate, one_world_rate

    from rllib_abmapper.evaluation import RandomPolicy
    from rllib_abmapper.policies.checkpoint import CheckpointPolicy

    policy = CheckpointPolicy(checkpoint)
    one_world_rate(env_config, policy, 1)  # warm-up: module, distance fields, allocator
    if mode == "one-world":
        wall, cpu = one_world_rate(env_config, policy, episodes)
    else:
        kind, batch = mode.rsplit(" ", 1)
        actor = RandomPolicy() if kind == "env only" else policy
        wall, cpu = batched_rate(env_config, actor, episodes, int(batch), 1)
    print(json.dumps({"wall": wall, "cpu": cpu, "rllib_abmapper": _where()}))


def _where() -> str:
    import rllib_abmapper

    return str(Path(rllib_abmapper.__file__).parent.parent)


def run_child(checkout: str, mode: str, checkpoint: str, env: dict, episodes: int) -> dict:
    environ = {**os.environ, "PYTHONPATH": str(Path(checkout).resolve())}
    cmd = [sys.executable, __file__, "--child", mode, checkpoint, json.dumps(env), str(episodes)]
    out = subprocess.run(cmd, env=environ, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(result["rllib_abmapper"]).resolve() != Path(checkout).resolve():
        raise SystemExit(f"{checkout}: the child imported {result['rllib_abmapper']}")
    return result


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        mode, checkpoint, env, episodes = sys.argv[2:6]
        child(mode, checkpoint, json.loads(env), int(episodes))
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", metavar="SCENARIO=CHECKPOINT")
    parser.add_argument("--env-yaml", nargs="*", default=[], metavar="SCENARIO=YAML")
    parser.add_argument("--checkouts", nargs="+", default=["/work/main", "."])
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    yamls = dict(item.split("=", 1) for item in args.env_yaml)
    width = max(len(c) for c in args.checkouts) + 2
    modes = ["one-world", f"batched {args.batch}", f"env only {args.batch}"]
    for item in args.checkpoints:
        scenario, _, checkpoint = item.partition("=")
        env = env_config_of(scenario, yamls.get(scenario))
        print(f"{scenario}: {checkpoint}, env_config {env}, {args.episodes} episodes; {load()}")
        rates: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for _ in range(args.repeats):
            for mode in modes:
                for checkout in args.checkouts:
                    r = run_child(checkout, mode, checkpoint, env, args.episodes)
                    rates.setdefault((checkout, mode), []).append((r["wall"], r["cpu"]))
            print(f"  (repeat done, {load()})", flush=True)
        base = [
            statistics.median(r[i] for r in rates[args.checkouts[0], "one-world"]) for i in (0, 1)
        ]
        print(
            f"  {'checkout':<{width}}{'loop':<14}{'per wall s':>12}{'ratio':>7}{'per CPU s':>12}{'ratio':>7}"
        )
        for (checkout, mode), values in rates.items():
            wall, cpu = (statistics.median(r[i] for r in values) for i in (0, 1))
            print(
                f"  {checkout:<{width}}{mode:<14}{wall:>12,.0f}{wall / base[0]:>7.2f}{cpu:>12,.0f}"
                f"{cpu / base[1]:>7.2f}   (CPU: {', '.join(f'{r[1]:,.0f}' for r in values)})"
            )
        print(f"  after: {load()}", flush=True)


if __name__ == "__main__":
    main()
