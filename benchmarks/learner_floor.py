"""The floor of the Learner: FLOPs of one gradient step per robot-step, and what this CPU does.

    python benchmarks/learner_floor.py [--yamls crowded_1_yield crowded_3] [--repeats 5]
        [--rows 1060]

For each tuned YAML it builds the real module (`ABMapperTorchRLModule` with the YAML's
`model_config`, the env's spaces) and a synthetic minibatch of the YAML's `minibatch_size` rows
of the scenario's team (every robot alive: the most work a row can hold), then:

* counts the FLOPs of one gradient step (actor forward, critic Q-values, `abmapper_losses`,
  backward) with `torch.utils.flop_counter.FlopCounterMode`, per part of the module, and of the
  per-agent targets' forward pass (`compute_values`, once per row and iteration);
* times that step and the targets pass with 1 and 2 torch threads, alternating, medians
  (the Adam steps and the soft target update of the Learner included);
* times a large float32 matrix product (2048^3) for the CPU's reachable peak;
* prints the robot-steps/s the gradient steps alone allow: `1024 env steps x N robots` over
  `ceil(num_epochs x rows / minibatch_size)` steps plus one targets pass over `rows` rows
  (`--rows`: the Learner's batch, 1024 env steps plus RLlib's one artificial row per episode
  chunk, 1060 in the measured crowded-I batches).

Nothing of RLlib runs (no connectors, no minibatch copies, no sampling): the figure is an upper
bound on what the tuned settings can train at on this machine. The load average is printed
before and after.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tuned_throughput import yaml_path

ENV_STEPS = 1024


def settings(name: str) -> dict:
    """The YAML's env config, model config and Learner settings."""
    from rllib_abmapper import tuned_yaml

    exp = tuned_yaml.load_experiments(str(yaml_path(name)))[0]
    space = tuned_yaml.build_param_space(exp)
    return {
        "env_config": space["env_config"],
        "model_config": space.get("model_config", {}),
        "minibatch_size": space.get("minibatch_size", 256),
        "num_epochs": space.get("num_epochs", 4),
        "actor_lr": space.get("actor_lr", 3e-4),
        "critic_lr": space.get("critic_lr", 1e-3),
        "tau": space.get("tau", 0.001),
    }


def build(cfg: dict):
    """The module of the YAML, its target critic and two Adam optimizers."""
    from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
    from rllib_abmapper.env.config import make_env_config
    from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

    env = TeamMAPFEnv(cfg["env_config"])
    model = dict(cfg["model_config"])
    model.setdefault("z_neighbours", make_env_config(cfg["env_config"]).z_neighbours)
    torch.manual_seed(0)
    module = ABMapperTorchRLModule(
        observation_space=env.observation_spaces["team"],
        action_space=env.action_spaces["team"],
        model_config=model,
    )
    module.make_target_networks()
    optimizers = [
        torch.optim.Adam(module.actor_parameters(), lr=cfg["actor_lr"]),
        torch.optim.Adam(module.critic_parameters(), lr=cfg["critic_lr"]),
    ]
    return module, optimizers, env.observation_spaces["team"]


def minibatch(module, space, rows: int, seed: int = 0) -> dict:
    """`rows` team rows: a 0/1 grid, every robot alive, random cells, actions and targets, and
    the critic's nearest-z masks (as `NeighbourMasks` puts them into the Learner's batch)."""
    num_actions = module.num_actions
    g = torch.Generator().manual_seed(seed)
    n, c, v, _ = space["grid"].shape
    d = space["vector"].shape[-1]
    obs = {
        "grid": (torch.rand(rows, n, c, v, v, generator=g) > 0.8).float(),
        "vector": torch.rand(rows, n, d, generator=g) * 2 - 1,
        "positions": torch.randint(0, 64, (rows, n, 2), generator=g).float(),
        "alive": torch.ones(rows, n),
    }
    return {
        "obs": obs,
        "neighbours": module.neighbour_masks(obs),
        "actions": torch.randint(0, num_actions, (rows, n), generator=g),
        "old_logits": torch.randn(rows, n, num_actions, generator=g),
        "pa_advantages": torch.randn(rows, n, generator=g),
        "pa_value_targets": torch.randn(rows, n, generator=g),
        "mask": torch.ones(rows, n, dtype=torch.bool),
    }


def gradient_step(
    module, optimizers, batch: dict, tau: float, backward_only: bool = False, before: bool = False
):
    """One step of `ABMapperTorchLearner` on `batch`: losses, backward, Adam, soft update.

    As the Learner runs it: the critic's nearest-z masks from the batch (`NeighbourMasks`); with
    `before`, as it ran before that saving (the masks in every step).
    """
    from rllib_abmapper.algorithms.abmapper.abmapper_learner import abmapper_losses, soft_update

    obs, actions = batch["obs"], batch["actions"]
    logits = module.actor_logits(obs)
    q = module.q_values(obs, actions, neighbours=None if before else batch["neighbours"])
    terms = abmapper_losses(
        logits,
        batch["old_logits"],
        q,
        actions,
        batch,
        batch["mask"],
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.3,
    )
    total = terms["policy_loss"] + 0.5 * terms["critic_loss"] - 0.01 * terms["entropy"]
    for opt in optimizers:
        opt.zero_grad(set_to_none=True)
    total.backward()
    if backward_only:
        return
    for opt in optimizers:
        opt.step()
    soft_update(module.get_target_network_pairs(), tau)


def targets_pass(module, batch: dict) -> None:
    """The per-agent targets' critic pass over a batch (the behaviour logits come with it) and
    the critic's nearest-z masks (`NeighbourMasks`)."""
    with torch.no_grad():
        module.q_values(batch["obs"], batch["actions"])
        module.neighbour_masks(batch["obs"])


def count_flops(fn) -> tuple[int, dict[str, int]]:
    """Total FLOPs of `fn()` and per part of the module (`Class.attribute` names).

    The per-part figures are only right for forward passes: torch attributes backward ops to
    modules by hooks, which misplaces the gradients of parallel branches.
    """
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False, depth=2)
    with counter:
        fn()
    per_module = {
        name: sum(ops.values())
        for name, ops in counter.get_flop_counts().items()
        if name.count(".") == 1
    }
    return counter.get_total_flops(), per_module


def attention_flops(rows: int, n: int, dim: int, backward: bool) -> int:
    """FLOPs of the critic's dense masked attention, which FlopCounterMode misses on CPU.

    Scores `q k^T` and the weighted sum each take `2 N^2 d` per team row (`d` over all heads);
    the backward pass twice that.
    """
    forward = rows * 4 * n * n * dim
    return forward * (3 if backward else 1)


def timed(fn, threads: int) -> tuple[float, float]:
    """Wall and CPU seconds of one call of `fn` with `threads` torch threads."""
    torch.set_num_threads(threads)
    start, cpu = time.perf_counter(), time.process_time()
    fn()
    seconds = time.perf_counter() - start, time.process_time() - cpu
    torch.set_num_threads(1)
    return seconds


def savings_ab(module, optimizers, batch: dict, tau: float, repeats: int) -> dict:
    """Median wall and CPU seconds of a gradient step before and after the masks' saving."""
    out: dict[str, list[tuple[float, float]]] = {"before": [], "after": []}
    for r in range(repeats + 1):
        for label in ("before", "after") if r % 2 else ("after", "before"):
            start, cpu = time.perf_counter(), time.process_time()
            gradient_step(module, optimizers, batch, tau, before=label == "before")
            if r:  # the first is a warm-up
                out[label].append((time.perf_counter() - start, time.process_time() - cpu))
    return {
        label: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
        for label, v in out.items()
    }


def gemm_peak(threads: int, size: int = 2048, repeats: int = 3) -> tuple[float, float]:
    """GFLOP/s of a `size`^3 float32 matrix product per wall and per CPU second (medians)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    timed(lambda: a @ b, threads)  # warm-up
    times = [timed(lambda: a @ b, threads) for _ in range(repeats)]
    flops = 2 * size**3 / 1e9
    return (
        flops / statistics.median(w for w, _ in times),
        flops / statistics.median(c for _, c in times),
    )


def first_layer_ab(rows: int, inputs: int, outputs: int, repeats: int) -> dict[str, float]:
    """Seconds of the encoders' first layers, forward and weight gradient: two or one fused.

    Actor and critic encoders each map the same `(rows, inputs)` window to `outputs`; fused would
    be one product with both weights stacked (`2 * outputs` wide), the same dot products (tried,
    not adopted: docs/results.md).
    """
    x = torch.rand(rows, inputs).round()
    w = [torch.randn(outputs, inputs, requires_grad=True) for _ in range(2)]
    b = [torch.zeros(outputs, requires_grad=True) for _ in range(2)]
    g = torch.randn(rows, 2 * outputs)

    def separate():
        for k in range(2):
            y = torch.nn.functional.linear(x, w[k], b[k])
            y.backward(g[:, k * outputs : (k + 1) * outputs])

    def fused():
        y = torch.nn.functional.linear(x, torch.cat(w), torch.cat(b))
        y.backward(g)

    out: dict[str, list[float]] = {"separate": [], "fused": []}
    for r in range(repeats + 1):
        for label, fn in (("separate", separate), ("fused", fused))[:: 1 if r % 2 else -1]:
            seconds = timed(fn, 1)[0]
            if r:  # the first is a warm-up
                out[label].append(seconds)
    return {label: statistics.median(v) for label, v in out.items()}


def report(name: str, repeats: int, rows: int) -> None:
    """Counts, times and prints the floor of one YAML (module docstring)."""
    cfg = settings(name)
    module, optimizers, space = build(cfg)
    n = space["grid"].shape[0]
    mb = cfg["minibatch_size"]
    steps = math.ceil(cfg["num_epochs"] * rows / mb)
    batch = minibatch(module, space, mb)
    full = minibatch(module, space, rows, seed=1)
    dim = getattr(module.critic, "heads", 0) and module.critic.heads * module.critic.head_dim
    step_flops, _ = count_flops(
        lambda: gradient_step(module, optimizers, batch, cfg["tau"], backward_only=True)
    )
    step_flops += attention_flops(mb, n, dim, backward=True)
    forward_flops, parts = count_flops(
        lambda: targets_pass(module, batch) or module.actor_logits(batch["obs"])
    )
    parts["NearestAttentionCritic.attention (SDPA)"] = attention_flops(mb, n, dim, False)
    forward_flops += parts["NearestAttentionCritic.attention (SDPA)"]
    target_flops, _ = count_flops(lambda: targets_pass(module, full))
    target_flops += attention_flops(rows, n, dim, backward=False)
    per_robot_step = (steps * step_flops + target_flops) / (ENV_STEPS * n)
    print(
        f"== {name}: {n} robots, minibatch {mb}, {steps} gradient steps + 1 targets pass over "
        f"{rows} rows per {ENV_STEPS} env steps; load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    print(
        f"  FLOPs per robot-row: gradient step {step_flops / (mb * n) / 1e6:.3f} M (forward + "
        f"backward), targets pass (critic forward) {target_flops / (rows * n) / 1e6:.3f} M; per "
        f"robot-step of an iteration {per_robot_step / 1e6:.2f} MFLOP; forward per robot-row "
        f"{forward_flops / (mb * n) / 1e6:.3f} M, of which (actor and critic encoders summed):"
    )
    for part, flops in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"    {part:<45}{flops / (mb * n) / 1e6:>8.4f} M/row ({flops / forward_flops:.1%})")
    step = lambda: gradient_step(module, optimizers, batch, cfg["tau"])
    target = lambda: targets_pass(module, full)
    for threads in (1, 2):  # warm-up
        timed(step, threads)
        timed(target, threads)
    secs: dict[int, dict[str, list[tuple[float, float]]]] = {1: {"step": [], "targets": []}}
    secs[2] = {"step": [], "targets": []}
    for r in range(repeats):
        for threads in (1, 2) if r % 2 == 0 else (2, 1):
            secs[threads]["step"].append(timed(step, threads))
            secs[threads]["targets"].append(timed(target, threads))
    rate = {}
    for threads in (1, 2):
        t_step = statistics.median(w for w, _ in secs[threads]["step"])
        t_target = statistics.median(w for w, _ in secs[threads]["targets"])
        learner_s = steps * t_step + t_target
        rate[threads] = ENV_STEPS * n / learner_s
        print(
            f"  {threads} thread(s): gradient step {t_step * 1e3:,.0f} ms "
            f"({step_flops / t_step / 1e9:.1f} GFLOP/s), targets pass {t_target * 1e3:,.0f} ms "
            f"({target_flops / t_target / 1e9:.1f} GFLOP/s); the Learner's compute "
            f"{learner_s:.2f} s per iteration -> at most {rate[threads]:,.0f} robot-steps/s "
            f"(steps per round: {[round(w * 1e3) for w, _ in secs[threads]['step']]} ms)",
            flush=True,
        )
    # Per CPU second of the one thread: what a core this process has to itself would do.
    c_step = statistics.median(c for _, c in secs[1]["step"])
    c_target = statistics.median(c for _, c in secs[1]["targets"])
    per_core = ENV_STEPS * n / (steps * c_step + c_target)
    print(
        f"  1 thread per CPU second: gradient step {c_step * 1e3:,.0f} ms "
        f"({step_flops / c_step / 1e9:.1f} GFLOP/s), targets pass {c_target * 1e3:,.0f} ms; "
        f"{per_core:,.0f} robot-steps/s per core-second of the Learner, {2 * per_core:,.0f} if "
        f"both cores did nothing else"
    )
    print(f"  2 threads / 1 thread: {rate[2] / rate[1]:.2f}x; load {os.getloadavg()[0]:.2f}")
    ab = savings_ab(module, optimizers, batch, cfg["tau"], 2 * repeats)
    (wall_b, cpu_b), (wall_a, cpu_a) = ab["before"], ab["after"]
    print(
        f"  gradient step before / after the critic's masks once per batch (medians of "
        f"{2 * repeats}, 1 thread): wall {wall_b * 1e3:,.0f} / {wall_a * 1e3:,.0f} ms "
        f"({wall_b / wall_a:.2f}x), CPU {cpu_b * 1e3:,.0f} / {cpu_a * 1e3:,.0f} ms "
        f"({cpu_b / cpu_a:.2f}x); load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    with torch.no_grad():
        mask_mb = statistics.median(
            timed(lambda: module.neighbour_masks(batch["obs"]), 1)[1] for _ in range(repeats)
        )
        mask_full = statistics.median(
            timed(lambda: module.neighbour_masks(full["obs"]), 1)[1] for _ in range(repeats)
        )
    print(
        f"  the critic's masks alone (CPU): {mask_mb * 1e3:,.0f} ms per minibatch, "
        f"{mask_full * 1e3:,.0f} ms per batch: {steps} x {mask_mb:.3f} - {mask_full:.3f} = "
        f"{steps * mask_mb - mask_full:.2f} s saved per iteration (of "
        f"{steps * c_step + c_target:.1f} s of the Learner's compute)",
        flush=True,
    )
    first = module.actor_encoder.trunk[1]
    ab = first_layer_ab(mb * n, first.in_features, first.out_features, repeats)
    print(
        f"  encoders' first layers ({mb * n} x {first.in_features} -> 2 x {first.out_features}, "
        f"forward + weight gradient, 1 thread): separate {ab['separate'] * 1e3:.1f} ms, fused "
        f"{ab['fused'] * 1e3:.1f} ms ({ab['separate'] / ab['fused']:.2f}x)",
        flush=True,
    )


def main() -> int:
    """Prints the CPU's peak and the floor of each YAML."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--yamls", nargs="+", default=["crowded_1_yield", "crowded_3"])
    parser.add_argument("--repeats", type=int, default=5, help="timed steps per thread count")
    parser.add_argument("--rows", type=int, default=1060, help="rows of the Learner's batch")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
    one, two = gemm_peak(1), gemm_peak(2)
    print(
        f"float32 2048^3 product: {one[0]:.1f} GFLOP/s on 1 thread ({one[1]:.1f} per CPU "
        f"second), {two[0]:.1f} on 2",
        flush=True,
    )
    for name in args.yamls:
        report(name, args.repeats, args.rows)
    print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
