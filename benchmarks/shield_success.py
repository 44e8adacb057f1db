"""Success of policies with and without a shield on the same held-out episodes, paired.

    python benchmarks/shield_success.py --scenario crowded_1 --policies lra_star:yield \\
        lra_star:pibt [--checkpoint DIR] [--set route_planning=around_finished] \\
        [--map-seeds 100 101 102 103 104 | --map-files A.txt B.txt] [--episodes 100] \\
        [--json OUT.jsonl]

A policy is `lra_star:SHIELD`, `lookahead:SHIELD` (`LookaheadPolicy`: LRA* planning against the
obstacle forecast), or `greedy:SHIELD` / `sampled:SHIELD` for `--checkpoint`
(`SHIELD` one of none, yield, pibt), or `guided:ORDER:PRIORITY[:KEY=VALUE,...]`
(`policies.guided_pibt.GuidedPIBTPolicy` with `--checkpoint`: LRA* + PIBT whose candidate order
or priority the learned module sets; e.g. `guided:go_wait:slack:stay_above=0.6`). Every policy plays episodes `--seed` + k (50000+, the
held-out convention) on every map; the table gives each policy's success rate, mean +- 95%
interval over all episodes, and its paired difference to the first policy over the same
episodes. With `--json`, one line per policy and map is written as it is done.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from typing import Any

import numpy as np
import torch

from rllib_abmapper.cli import _key_values
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def make_policy(spec: str, checkpoint: str | None) -> Any:
    """The policy of a `KIND:SHIELD` spec."""
    kind, _, shield = spec.partition(":")
    if kind == "lra_star":
        return LRAStarPolicy(shield=shield or "yield")
    if kind == "guided":
        from rllib_abmapper.policies.guided_pibt import GuidedPIBTPolicy

        order, _, rest = shield.partition(":")
        priority, _, options = rest.partition(":")
        kwargs = {k: float(v) for k, _, v in (o.partition("=") for o in options.split(",") if o)}
        if "stuck_after" in kwargs:
            kwargs["stuck_after"] = int(kwargs["stuck_after"])
        return GuidedPIBTPolicy(checkpoint, order or "lra_star", priority or "slack", **kwargs)
    if kind == "lookahead":
        from rllib_abmapper.policies.lookahead import LookaheadPolicy

        return LookaheadPolicy(shield=shield or "yield")
    from rllib_abmapper.policies.checkpoint import CheckpointPolicy

    if checkpoint is None or kind not in ("greedy", "sampled"):
        raise SystemExit(
            f"{spec}: expected lra_star:SHIELD, lookahead:SHIELD, or greedy/sampled:SHIELD with --checkpoint"
        )
    return CheckpointPolicy(checkpoint, greedy=kind == "greedy", shield=shield or "none")


def interval(values: np.ndarray) -> tuple[float, float]:
    """Mean and 95% half-width (normal approximation) of `values`."""
    return float(values.mean()), float(1.96 * values.std(ddof=1) / math.sqrt(values.size))


def main() -> None:
    """Runs every policy on every map and prints the paired table."""
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="crowded_1")
    parser.add_argument("--policies", nargs="+", required=True)
    parser.add_argument("--checkpoint")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE")
    maps = parser.add_mutually_exclusive_group()
    maps.add_argument("--map-seeds", nargs="+", type=int, default=[100, 101, 102, 103, 104])
    maps.add_argument("--map-files", nargs="+")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=50000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--json")
    args = parser.parse_args()

    base = {"scenario": args.scenario, **_key_values(args.set, "--set", True)}
    sources = (
        [{"map_file": f} for f in args.map_files]
        if args.map_files
        else [{"map_seed": m} for m in args.map_seeds]
    )
    out = open(args.json, "a") if args.json else None  # noqa: SIM115 (closed below)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    success: dict[str, list[float]] = {}
    for spec in args.policies:
        policy = make_policy(spec, args.checkpoint)
        success[spec] = []
        for source in sources:
            config = {**base, **source}
            start = time.perf_counter()
            report = evaluate(config, policy, args.episodes, args.seed, args.batch_size)
            rates = [e["success_rate"] for e in report.episodes]
            success[spec] += rates
            agent = sum(e["agent_collisions"] for e in report.episodes)
            line = {"policy": spec, "env_config": config, "seed": args.seed, "success": rates}
            line.update(agent_collisions=agent, seconds=time.perf_counter() - start)
            if out is not None:
                out.write(json.dumps(line) + "\n")
                out.flush()
            print(
                f"{spec:<30}{source}  {np.mean(rates):.4f}  ({line['seconds']:.0f} s)", flush=True
            )
    first = np.array(success[args.policies[0]])
    width = max(18, *(len(p) + 2 for p in args.policies))
    print(f"{'policy':<{width}}{'success % (95% CI)':>22}{'paired - ' + args.policies[0]:>30}")
    for spec, rates in success.items():
        mean, ci = interval(np.array(rates) * 100)
        diff, dci = interval((np.array(rates) - first) * 100)
        print(f"{spec:<{width}}{f'{mean:.2f} +- {ci:.2f}':>22}{f'{diff:+.2f} +- {dci:.2f}':>30}")
    print(
        f"{first.size} episodes per policy; load average after: "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    if out is not None:
        out.close()


if __name__ == "__main__":
    main()
