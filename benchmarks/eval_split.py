"""Where batched evaluation of a learned policy spends its CPU time: the env or the policy.

    python benchmarks/eval_split.py crowded_1=CKPT1 [--env-yaml crowded_1=YAML]
        [--episodes 32] [--batch 16] [--repeats 2]

`evaluate(..., batch_size=B)` with the worlds' `step` and `reset` and the policy's `act_batch`
(its module forward, sampling and stacking) wrapped by CPU-time counters; the rest is the loop
itself. Inside `act_batch` (rows starting with "-", part of it): the lean forward
(`ActorPass.__call__`: stacking, network, mask), the re-decisions' exact one-world forwards
(`ActorPass.reference`) and the decisions from logits (`choose_actions`). Prints CPU microseconds per agent-step (active agents x env steps) of each part, their
share, and the episodes' mean length, for the repeat with the least CPU time. Run it with
`PYTHONPATH=CHECKOUT` to measure another checkout of the package.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from env_step_cost import cpu_timed
from eval_checkouts import env_config_of

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.policies import actor_pass, logit_actions
from rllib_abmapper.policies.checkpoint import CheckpointPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", metavar="SCENARIO=CHECKPOINT")
    parser.add_argument("--env-yaml", nargs="*", default=[], metavar="SCENARIO=YAML")
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    spent: dict[str, float] = {}
    calls: dict[str, int] = {}

    GridWorld.step = cpu_timed(GridWorld.step, "env step", spent, calls)
    GridWorld.reset = cpu_timed(GridWorld.reset, "env reset", spent, calls)
    CheckpointPolicy.act_batch = cpu_timed(
        CheckpointPolicy.act_batch, "policy act_batch", spent, calls
    )
    nested = {
        "- lean forward": (actor_pass.ActorPass, "__call__"),
        "- re-decisions": (actor_pass.ActorPass, "reference"),
        "- choose_actions": (logit_actions, "choose_actions"),
    }
    for key, (owner, name) in nested.items():
        setattr(owner, name, cpu_timed(getattr(owner, name), key, spent, calls))
    yamls = dict(item.split("=", 1) for item in args.env_yaml)
    import rllib_abmapper

    print(f"package: {Path(rllib_abmapper.__file__).parent}")
    for item in args.checkpoints:
        scenario, _, path = item.partition("=")
        env = env_config_of(scenario, yamls.get(scenario))
        policy = CheckpointPolicy(path)
        evaluate(env, policy, 2, 0, batch_size=2)  # warm-up
        best = None
        for _ in range(args.repeats):
            spent.clear()
            cpu = time.process_time()
            report = evaluate(env, policy, args.episodes, 0, batch_size=args.batch)
            cpu = time.process_time() - cpu
            if best is None or cpu < best[0]:
                best = (cpu, report, dict(spent))
        cpu, report, parts = best
        steps = report.agent_steps
        length = np.mean([e["episode_length"] for e in report.episodes])
        print(
            f"{scenario}: {args.episodes} episodes (mean length {length:.1f}), batch {args.batch}:"
            f" {steps:,} agent-steps, {steps / cpu:,.0f} per CPU s; load "
            + " ".join(f"{x:.2f}" for x in os.getloadavg())
        )
        parts["loop (rest)"] = cpu - sum(v for k, v in parts.items() if not k.startswith("-"))
        for key, value in parts.items():
            print(f"  {key:<18}{value / steps * 1e6:>8.1f} us/agent-step {value / cpu:>6.0%}")


if __name__ == "__main__":
    main()
