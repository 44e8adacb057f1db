"""One checkpoint at other team sizes, zero-shot, beside LRA* on the same held-out episodes.

    python benchmarks/zero_shot_team_sizes.py CHECKPOINT --out DIR [--episodes 100]
        [--trained-there crowded_3-175=CKPT3 non_crowded-70=CKPT_NC]

Plays a checkpoint (sampled actions, as `abmapper evaluate` without `--greedy`) and LRA* on
`map_seed` 100-104 x `--episodes` episodes (seeds 50000+) of each team setting below, under
`agent_conflicts: yield` and `route_planning: around_finished` (the settings `crowded_1.yaml`
trains with; with `--paper-rules` the paper's conflict rule instead, the learned team yielding
as LRA* does, `--yield-conflicts`: the README's results table), and prints per setting both
success rates with 95% intervals and their paired difference over the shared episodes. Each
(setting, map, policy) is one `evaluate` call, the numbers of `abmapper evaluate --seed 50000
--set map_seed=M ...`; its episodes go to `DIR/<setting>-<map>-<policy>.jsonl` as they end, and
a rerun skips the files already complete.

`--trained-there SETTING=CHECKPOINT` adds, for that setting, the checkpoint trained there, on
the same episodes: its success rate and the paired difference zero-shot minus trained-there
(issue 17's target: within 1 point).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.policies.checkpoint import CheckpointPolicy
from rllib_abmapper.policies.lra_star import LRAStarPolicy

#: (name, env_config): crowded I at three team sizes, then the 60 x 65 map's two scenarios.
SETTINGS = (
    ("crowded_1-20", {"scenario": "crowded_1", "num_agents": 20}),
    ("crowded_1-35", {"scenario": "crowded_1"}),
    ("crowded_1-50", {"scenario": "crowded_1", "num_agents": 50}),
    ("non_crowded-70", {"scenario": "non_crowded"}),
    ("crowded_3-175", {"scenario": "crowded_3"}),
)
RULES = {"agent_conflicts": "yield", "route_planning": "around_finished"}
PAPER_RULES = {"route_planning": "around_finished"}
SEED = 50000


def play(checkpoint: str, name: str, world: dict[str, Any], policy: str, args: Any) -> list:
    """The episodes' success rates of one `evaluate` call, from its file when complete.

    `policy` is `learned` (the zero-shot checkpoint), `there` (the checkpoint trained in this
    setting, `checkpoint` then names it) or `lra_star`.
    """
    rules = "-paper" if args.paper_rules else ""
    path = Path(args.out) / f"{name}{rules}-{world['map_seed']}-{policy}.jsonl"
    if path.is_file():
        lines = [json.loads(line) for line in path.read_text().splitlines()]
        if len(lines) == args.episodes:
            return [r["success_rate"] for r in sorted(lines, key=lambda r: r["episode"])]
    maker = (
        (lambda: CheckpointPolicy(checkpoint, seed=SEED, yield_to_priority=args.paper_rules))
        if policy in ("learned", "there")
        else (lambda: LRAStarPolicy(seed=SEED))
    )
    partial = path.with_suffix(".part")
    with partial.open("w") as out:

        def on_episode(k: int, metrics: dict[str, float]) -> None:
            out.write(json.dumps({"episode": k, "success_rate": metrics["success_rate"]}) + "\n")
            out.flush()

        report = evaluate(
            world, maker(), args.episodes, SEED, batch_size=args.batch_size, on_episode=on_episode
        )
    partial.replace(path)
    return [e["success_rate"] for e in report.episodes]


def interval(values: np.ndarray) -> str:
    """`mean +- 95%` in points."""
    ci = 1.96 * values.std(ddof=1) / math.sqrt(values.size)
    return f"{100 * values.mean():.2f} +- {100 * ci:.2f}"


def main() -> None:
    """Runs every setting and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--out", required=True, help="folder of the per-run JSON lines")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--map-seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--settings", nargs="+", default=[name for name, _ in SETTINGS])
    parser.add_argument(
        "--paper-rules", action="store_true", help="the paper's conflict rule, the team yielding"
    )
    parser.add_argument(
        "--trained-there",
        nargs="+",
        default=[],
        metavar="SETTING=CHECKPOINT",
        help="the checkpoint trained in a setting, played beside the zero-shot one",
    )
    args = parser.parse_args()
    there = dict(item.split("=", 1) for item in args.trained_there)
    unknown = sorted(set(there) - {name for name, _ in SETTINGS})
    if unknown:
        parser.error(
            f"--trained-there: unknown setting {unknown}; known: {[n for n, _ in SETTINGS]}"
        )
    Path(args.out).mkdir(parents=True, exist_ok=True)

    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    rows = []
    for name, config in SETTINGS:
        if name not in args.settings:
            continue
        start = time.perf_counter()
        rates: dict[str, list[float]] = {"learned": [], "lra_star": []}
        if name in there:
            rates["there"] = []
        for map_seed in args.map_seeds:
            world = {**config, **(PAPER_RULES if args.paper_rules else RULES), "map_seed": map_seed}
            for policy in rates:
                checkpoint = there[name] if policy == "there" else args.checkpoint
                rates[policy] += play(checkpoint, name, world, policy, args)
        learned, lra = (np.array(rates[p]) for p in ("learned", "lra_star"))
        trained = np.array(rates.get("there", []))
        there_columns = (
            f"{interval(trained):>16}{interval(learned - trained):>16}"
            if trained.size
            else f"{'-':>16}{'-':>16}"
        )
        row = (
            f"{name:<16}{interval(learned):>16}{interval(lra):>16}{interval(learned - lra):>16}"
            f"{there_columns}{learned.size:>6}{time.perf_counter() - start:>8.0f}"
        )
        rows.append(row)
        print(row, flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"{'setting':<16}{'zero-shot %':>16}{'LRA* %':>16}{'minus LRA*':>16}"
        f"{'trained there %':>16}{'minus there':>16}{'n':>6}{'s':>8}"
    )
    print("\n".join(rows))


if __name__ == "__main__":
    main()
