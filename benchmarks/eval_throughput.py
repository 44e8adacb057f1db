"""Evaluation rate of a learned policy: the one-world loop against batched evaluation.

    python benchmarks/eval_throughput.py crowded_1=CKPT1 crowded_3=CKPT3 [--episodes 8]
        [--repeats 3] [--batch-sizes 16 32] [--workers 1 2] [--greedy] [--precision fp32 bf16]
        [--module-forward] [--forward-only] [--env-yaml crowded_1=YAML]

Per scenario, in one process and alternating on the same episodes (seeds 0, 1, ...):

* `one-world`: the loop `evaluate` ran before batching: one world, one module forward of one env
  step per step, as `CheckpointPolicy.act` made it then (`pre_batching_act`);
* `batched B`: `evaluate(..., batch_size=B)`, one forward per step for B worlds
  (`policies.actor_pass`, per `--precision`); with `x W workers` (`--workers` above 1) the
  same with `workers=W`, worker processes started inside the timing as `abmapper evaluate
  --workers W` starts them (the wall rate a user sees; CPU includes the workers' own);
* `batched B, module forward` (`--module-forward`): the same through the module's own
  `actor_logits`, as before the lean pass;
* `env only B`: the same batched loop with uniformly random actions, the rate of stepping the
  worlds alone (what a world axis in the env core could speed up; the rest is the policy).

Reports agent-steps (active agents x env steps) per wall second and per CPU second of this
process and its finished worker processes (what the loop costs whatever else runs on the
machine), the median over `--repeats`, the ratio to the one-world loop's median, and the load
average before and after each scenario. Any checkpoint of `abmapper train` for the scenario's
team size works; the rate depends on how long its agents stay active (a barely trained policy
times out, a trained one finishes early). The env config is the scenario preset, or the
`env_config` of a tuned YAML (`--env-yaml`, e.g. the one the checkpoint was trained with).

`--forward-only`: instead, the forward alone (no env step, no decisions) per world-step, in ms,
on B worlds taken mid-episode: the module's `actor_logits` against the lean pass at each
precision, alternating, the median of `--repeats` x 10 calls, per wall and per CPU second
(ratio: the module's CPU time over the pass's).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from eval_checkouts import env_config_of

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import RandomPolicy, evaluate
from rllib_abmapper.multi_agent_envs import team_observation
from rllib_abmapper.policies.checkpoint import CheckpointPolicy
from rllib_abmapper.policies.precision import PRECISIONS


def pre_batching_act(policy: CheckpointPolicy, world: GridWorld) -> np.ndarray:
    """`CheckpointPolicy.act` as it was before batching (the baseline), without yielding."""
    grid, vector = world.last_observation
    obs = {k: torch.from_numpy(v)[None] for k, v in team_observation(world, grid, vector).items()}
    with torch.no_grad():
        logits = policy.module.actor_logits(obs)[0]
    if policy.greedy:
        return logits.argmax(-1).numpy()
    probs = torch.softmax(logits, dim=-1)
    return torch.multinomial(probs, 1, generator=policy.generator)[:, 0].numpy()


def one_world_rate(
    env_config: dict, policy: CheckpointPolicy, episodes: int
) -> tuple[float, float]:
    """Agent-steps per wall second and per CPU second of the pre-batching loop."""
    world = GridWorld(env_config)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(episodes):
        world.reset(seed=k)
        while not world.episode_over:
            steps += int(world.active.sum())
            world.step(pre_batching_act(policy, world))
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def batched_rate(
    env_config: dict, policy, episodes: int, batch: int, workers: int
) -> tuple[float, float]:
    """Agent-steps per wall and per CPU second of `evaluate` (CPU: this process and workers)."""
    cpu = _cpu_with_workers()
    start = time.perf_counter()
    report = evaluate(env_config, policy, episodes, 0, batch_size=batch, workers=workers)
    wall = time.perf_counter() - start  # includes the check and the workers' start-up
    return report.agent_steps / wall, report.agent_steps / (_cpu_with_workers() - cpu)


def _cpu_with_workers() -> float:
    """CPU seconds of this process and of its children that have ended (evaluate's workers)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def forward_only(scenario: str, path: str, batch_sizes: list[int], repeats: int) -> None:
    """Prints ms per world-step of the module's forward and of the lean pass (fp32, bf16)."""
    env_config = {"scenario": scenario}
    passes = {p: CheckpointPolicy(path, precision=p).actor for p in PRECISIONS}
    print(f"{scenario}: forward only, ms per world-step, {load()}")
    for b in batch_sizes:
        worlds = []
        policy = RandomPolicy(seed=b)
        for k in range(b):
            world = GridWorld(env_config)
            world.reset(seed=k)
            for _ in range(k % 8):  # mid-episode: trails, some agents finished
                world.step(policy.act(world))
            worlds.append(world)
        calls = {"module actor_logits": passes["fp32"].reference}
        calls.update({f"lean {p}": passes[p] for p in PRECISIONS})
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in calls}
        for _ in range(repeats * 10):
            for name, call in calls.items():
                start, cpu = time.perf_counter(), time.process_time()
                call(worlds)
                wall = (time.perf_counter() - start) * 1e3 / b
                times[name].append((wall, (time.process_time() - cpu) * 1e3 / b))
        base = statistics.median(t[1] for t in times["module actor_logits"])
        for name, values in times.items():
            wall, cpu = (statistics.median(t[i] for t in values) for i in (0, 1))
            print(f"  B={b:<3} {name:<22}{wall:>8.3f} ms wall{cpu:>8.3f} ms CPU{base / cpu:>7.2f}x")
    print(f"  after: {load()}", flush=True)


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", metavar="SCENARIO=CHECKPOINT")
    parser.add_argument("--episodes", type=int, default=8, help="episodes per timing")
    parser.add_argument(
        "--baseline-episodes", type=int, help="episodes of the one-world loop (--episodes)"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[16, 32])
    parser.add_argument("--workers", type=int, nargs="+", default=[1])
    parser.add_argument("--env-yaml", nargs="*", default=[], metavar="SCENARIO=YAML")
    parser.add_argument("--greedy", action="store_true", help="greedy actions (default sampled)")
    parser.add_argument("--precision", nargs="+", choices=PRECISIONS, default=["fp32"])
    parser.add_argument(
        "--module-forward", action="store_true", help="also batched via the module's forward"
    )
    parser.add_argument("--forward-only", action="store_true", help="time the forward alone")
    args = parser.parse_args()
    torch.set_num_threads(1)
    yamls = dict(item.split("=", 1) for item in args.env_yaml)
    for item in args.checkpoints:
        scenario, _, path = item.partition("=")
        if args.forward_only:
            forward_only(scenario, path, args.batch_sizes, args.repeats)
            continue
        env_config = env_config_of(scenario, yamls.get(scenario))
        policy = CheckpointPolicy(path, greedy=args.greedy)
        policies = {
            p: CheckpointPolicy(path, greedy=args.greedy, precision=p) for p in args.precision
        }
        if args.module_forward:
            policies["fp32, module forward"] = CheckpointPolicy(path, greedy=args.greedy)
            policies["fp32, module forward"].actor.lean = False  # `actor_logits`, as before
        print(f"{scenario}: {path} ({'greedy' if args.greedy else 'sampled'}), {load()}")
        one_world_rate(env_config, policy, 1)  # warm-up: module, distance fields, allocator
        rates: dict[str, list[tuple[float, float]]] = {"one-world": []}
        for _ in range(args.repeats):
            episodes = args.baseline_episodes or args.episodes  # its first episodes: the same rate
            rates["one-world"].append(one_world_rate(env_config, policy, episodes))
            for b in args.batch_sizes:
                for label, batched in policies.items():
                    for workers in args.workers:
                        name = f"batched {b} {label}"
                        if workers > 1:
                            name += f" x {workers} workers"
                        rate = batched_rate(env_config, batched, args.episodes, b, workers)
                        rates.setdefault(name, []).append(rate)
                env_rate = batched_rate(env_config, RandomPolicy(), args.episodes, b, 1)
                rates.setdefault(f"env only {b}", []).append(env_rate)
        base = [statistics.median(r[i] for r in rates["one-world"]) for i in (0, 1)]
        print(
            f"  {'':<36}{'per wall s':>12}{'ratio':>7}{'per CPU s':>12}{'ratio':>7}   wall s each"
        )
        for name, values in rates.items():
            wall, cpu = (statistics.median(r[i] for r in values) for i in (0, 1))
            print(
                f"  {name:<36}{wall:>12,.0f}{wall / base[0]:>7.2f}{cpu:>12,.0f}"
                f"{cpu / base[1]:>7.2f}   ({', '.join(f'{r[0]:,.0f}' for r in values)})"
            )
        print(f"  after: {load()}", flush=True)


if __name__ == "__main__":
    main()
