"""Training throughput of the tuned YAMLs: robot-steps/s of sampling, learning and iterations.

    python benchmarks/tuned_throughput.py [--yamls crowded_1_yield crowded_1 crowded_3]
        [--iterations 3] [--rounds 1] [--baseline /work/main] [--set KEY=VALUE ...]
        [--variant NAME:KEY=VALUE ...] [--profile DIR]

Each YAML (`tuned_examples/abmapper/<name>.yaml`, or a path) is built as `abmapper train` builds
it (its `config` with the Learner in the driver process, `torch.set_num_threads(1)`), runs one
warm-up iteration, then `--iterations` timed `train()` calls. Per iteration it reports robot-steps/s
(team size x env steps sampled, over seconds) of the whole iteration, of sampling alone (PPO's
`synchronous_parallel_sample` call) and of learning alone (`learner_group.update`: the learner
connector with the per-agent targets and every gradient step); medians over the timed iterations.

`--baseline CHECKOUT` runs the same measurement with `PYTHONPATH=CHECKOUT` (another checkout of
this package, e.g. the main branch), alternating with this checkout in fresh processes,
`--rounds` times, and prints both and their ratio: side by side in one run, under the same load.
The YAMLs are always this checkout's, so both sides train the same settings (`--set` overrides
apply to this checkout only, e.g. `--set learner_precision=bf16`).
`--variant bf16:learner_precision=bf16` adds a further side: this checkout with that override
(`NAME:K=V,K=V`), in the same alternation.
The load average is printed before and after every measurement.

`--learner-ab` instead times the Learner alone in one process: one warm-up iteration, then the
same sampled episodes (copied each time) through `learner_group.update` under each variant in
turn, `--rounds` times: `rllib-fp32` (RLlib's minibatch iterator, fp32: the Learner before these
changes), `gathered-fp32` (`GatheredMinibatches`) and `gathered-bf16` (`learner_precision:
bf16`). Same process, same batch, interleaved: the per-fix figures with the least noise. Each
is reported per wall second and per CPU second of the process (`time.process_time`: on a shared
machine the latter moves less with the load; for one thread it is the work done).
`--ab threads` compares `learner_threads` 1 and 2; `--ab savings` the Learner `before` the
critic's nearest-z masks were computed once per batch (`NeighbourMasks`) and the two encoders'
first layers fused (`encode_agents_pair`), with each (`masks`, `fused`) and with `both`.

`--profile DIR` instead runs one warm-up and one iteration under cProfile per YAML and writes
`DIR/<name>.prof` plus the top functions by cumulative time.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_YAMLS = ("crowded_1_yield", "crowded_1", "crowded_3")


def yaml_path(name: str) -> Path:
    """A tuned YAML by name (`tuned_examples/abmapper/<name>.yaml`) or by path."""
    path = Path(name)
    return (
        path
        if path.suffix in (".yaml", ".yml")
        else ROOT / "tuned_examples" / "abmapper" / (f"{name}.yaml")
    )


def _parse_sets(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, _, raw = pair.partition("=")
        try:
            out[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key] = raw
    return out


def build(path: Path, overrides: dict):
    """The algorithm of a tuned YAML, Learner and EnvRunners as the YAML sets them."""
    from ray.tune.registry import get_trainable_cls

    from rllib_abmapper import tuned_yaml

    exp = tuned_yaml.load_experiments(str(path))[0]
    space = {**tuned_yaml.build_param_space(exp), **overrides}
    config = get_trainable_cls(exp.run).get_default_config().update_from_dict(space)
    return config.build_algo(), config


class _Timer:
    """Wraps a callable and adds its wall time to `seconds`."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def worker(path: Path, iterations: int, overrides: dict, profile_dir: str | None) -> dict:
    """Builds and times one YAML in this process; returns the per-iteration rates."""
    import ray
    import torch
    from ray.rllib.algorithms.ppo import ppo as ppo_module

    import rllib_abmapper
    from rllib_abmapper.env.config import make_env_config

    torch.set_num_threads(1)
    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    algo, config = build(path, overrides)
    robots = make_env_config(config.env_config).num_agents
    sample = _Timer(ppo_module.synchronous_parallel_sample)
    ppo_module.synchronous_parallel_sample = sample
    update = _Timer(algo.learner_group.update)
    algo.learner_group.update = update
    rows = []
    try:
        last = 0
        for i in range(iterations + 1):
            sample.seconds = update.seconds = 0.0
            start = time.perf_counter()
            if profile_dir and i == 1:
                import cProfile
                import pstats

                prof = cProfile.Profile()
                prof.enable()
                result = algo.train()
                prof.disable()
                out = Path(profile_dir) / f"{path.stem}.prof"
                prof.dump_stats(out)
                pstats.Stats(prof).sort_stats("cumulative").print_stats(45)
            else:
                result = algo.train()
            wall = time.perf_counter() - start
            steps = result["num_env_steps_sampled_lifetime"] - last
            last = result["num_env_steps_sampled_lifetime"]
            if i:  # the first is a warm-up
                rows.append(
                    {
                        "iteration": steps * robots / wall,
                        "sampling": steps * robots / sample.seconds,
                        "learning": steps * robots / update.seconds,
                        "seconds": wall,
                    }
                )
    finally:
        algo.stop()
        ray.shutdown()
    return {
        "robots": robots,
        "module": rllib_abmapper.__file__,
        "rows": rows,
    }


def learner_variants(learner, ab: str) -> dict:
    """`--ab` sets: variant name -> a function that puts the Learner into that variant."""
    import functools

    from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner

    def setter(iterator=None, precision="fp32", threads=1):
        def apply():
            if iterator is None:
                learner.__dict__.pop("_create_iterator_if_necessary", None)
            else:
                learner._create_iterator_if_necessary = iterator
            learner.precision, learner.threads = precision, threads

        return apply

    if ab == "precision":
        rllib_iterator = functools.partial(PPOTorchLearner._create_iterator_if_necessary, learner)
        return {
            "rllib-fp32": setter(rllib_iterator),
            "gathered-fp32": setter(),
            "gathered-bf16": setter(precision="bf16"),
        }
    if ab == "threads":
        return {"threads-1": setter(threads=1), "threads-2": setter(threads=2)}
    if ab == "savings":
        return {
            name: saving(learner, masks=masks, fused=fused)
            for name, masks, fused in (
                ("before", False, False),
                ("masks", True, False),
                ("fused", False, True),
                ("both", True, True),
            )
        }
    raise SystemExit(f"tuned_throughput: --ab must be precision, threads or savings, got {ab!r}")


def saving(learner, *, masks: bool, fused: bool):
    """A setter for the Learner with or without `NeighbourMasks` and the fused encoders."""
    from rllib_abmapper.algorithms.abmapper.neighbour_masks import NeighbourMasks
    from rllib_abmapper.algorithms.team.team_config import TEAM_POLICY

    module = learner.module[TEAM_POLICY].unwrapped()

    def apply():
        pipeline = learner._learner_connector
        pipeline.remove("NeighbourMasks")
        if masks:
            pipeline.append(NeighbourMasks())
        # Without fusion forward_train is the actor's forward: the loss encodes for the critic.
        module.__dict__.pop("_forward_train", None)
        if not fused:
            module._forward_train = module._forward

    return apply


def learner_ab(path: Path, rounds: int, overrides: dict, ab: str = "precision") -> None:
    """Prints the Learner's robot-steps/s on one batch under each variant (module docstring)."""
    import copy

    import ray
    import torch

    import rllib_abmapper
    from rllib_abmapper.env.config import make_env_config

    torch.set_num_threads(1)
    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    algo, config = build(path, overrides)
    robots = make_env_config(config.env_config).num_agents
    learner = algo.learner_group._learner
    captured = {}
    update = algo.learner_group.update

    def capture(**kwargs):
        captured.update(copy.deepcopy(kwargs))
        return update(**kwargs)

    algo.learner_group.update = capture
    algo.train()
    algo.learner_group.update = update
    steps = sum(e.env_steps() for e in captured["episodes"])
    variants = learner_variants(learner, ab)
    rates: dict[str, list[float]] = {name: [] for name in variants}
    cpu_rates: dict[str, list[float]] = {name: [] for name in variants}
    try:
        for r in range(rounds):
            for name in variants if r % 2 == 0 else reversed(variants):
                variants[name]()
                kwargs = copy.deepcopy(captured)
                start, cpu_start = time.perf_counter(), time.process_time()
                update(**kwargs)
                rates[name].append(steps * robots / (time.perf_counter() - start))
                cpu_rates[name].append(steps * robots / (time.process_time() - cpu_start))
                print(
                    f"  {name}: {rates[name][-1]:,.0f} wall, {cpu_rates[name][-1]:,.0f} per CPU "
                    f"second, load {os.getloadavg()[0]:.2f}",
                    flush=True,
                )
    finally:
        algo.stop()
        ray.shutdown()
    base = statistics.median(next(iter(rates.values())))
    cpu_base = statistics.median(next(iter(cpu_rates.values())))
    print(
        f"{path.stem} ({robots} robots, {steps} env steps): Learner robot-steps/s, "
        f"median of {rounds}: wall, and per CPU second of this process (all its threads)"
    )
    for name, values in rates.items():
        med, cpu = statistics.median(values), statistics.median(cpu_rates[name])
        print(f"  {name:<15}{med:>10,.0f}{med / base:>8.2f}x{cpu:>10,.0f}{cpu / cpu_base:>8.2f}x")


def _spawn(checkout: Path | None, sets: list[str], args: argparse.Namespace, name: str) -> dict:
    env = dict(os.environ)
    cmd = [sys.executable, __file__, "--worker", name, "--iterations", str(args.iterations)]
    cmd += [arg for pair in sets for arg in ("--set", pair)]
    if checkout is not None:
        env["PYTHONPATH"] = str(checkout)
    load_before = os.getloadavg()[0]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode:
        sys.stderr.write(proc.stderr[-3000:])
        raise SystemExit(f"tuned_throughput: the worker for {name} failed ({checkout or 'here'})")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["load"] = (load_before, os.getloadavg()[0])
    return result


def _median(results: list[dict], key: str) -> float:
    return statistics.median(row[key] for res in results for row in res["rows"])


def main() -> int:
    """Runs the YAMLs here (and in the baseline checkout), prints the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--yamls", nargs="+", default=list(DEFAULT_YAMLS))
    parser.add_argument("--iterations", type=int, default=3, help="timed, after one warm-up")
    parser.add_argument("--rounds", type=int, default=1, help="alternations with --baseline")
    parser.add_argument("--baseline", type=Path, help="another checkout to measure side by side")
    parser.add_argument("--set", action="append", default=[], help="config KEY=VALUE, here only")
    parser.add_argument(
        "--variant", action="append", default=[], help="NAME:KEY=VALUE[,KEY=VALUE], a side here"
    )
    parser.add_argument("--profile", metavar="DIR", help="cProfile one iteration per YAML")
    parser.add_argument("--learner-ab", action="store_true", help="Learner variants, in-process")
    parser.add_argument(
        "--ab", default="precision", help="--learner-ab variants: precision, threads or savings"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        res = worker(yaml_path(args.worker), args.iterations, _parse_sets(args.set), None)
        print(json.dumps(res))
        return 0
    if args.learner_ab:
        print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
        for name in args.yamls:
            learner_ab(yaml_path(name), args.rounds, _parse_sets(args.set), args.ab)
        print(f"load after: {os.getloadavg()[0]:.2f}")
        return 0
    if args.profile:
        Path(args.profile).mkdir(parents=True, exist_ok=True)
        for name in args.yamls:
            print(f"== {name}, load {os.getloadavg()[0]:.2f}", flush=True)
            res = worker(yaml_path(name), 1, _parse_sets(args.set), args.profile)
            print(json.dumps(res), flush=True)
        return 0
    sides = [("here", None, args.set)]
    sides += [("baseline", args.baseline, [])] if args.baseline else []
    for variant in args.variant:
        label, _, pairs = variant.partition(":")
        sides.append((label, None, [*args.set, *pairs.split(",")]))
    print(
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; robot-steps/s, median of "
        f"{args.iterations} iteration(s) after a warm-up x {args.rounds} round(s); "
        f"overrides here: {args.set or 'none'}"
    )
    for name in args.yamls:
        results: dict[str, list[dict]] = {label: [] for label, *_ in sides}
        for r in range(args.rounds):
            # Alternate which side goes first, so a load trend does not favour one side.
            for label, checkout, sets in sides if r % 2 == 0 else sides[::-1]:
                res = _spawn(checkout, sets, args, name)
                results[label].append(res)
                print(
                    f"  {name} {label}: load {res['load'][0]:.2f} -> {res['load'][1]:.2f}, "
                    f"iterations {[round(row['iteration']) for row in res['rows']]}, "
                    f"learning {[round(row['learning']) for row in res['rows']]} "
                    f"({res['module']})",
                    flush=True,
                )
        robots = results["here"][0]["robots"]
        print(f"{name} ({robots} robots)")
        print(f"  {'side':<10}{'iteration':>11}{'sampling':>11}{'learning':>11}")
        for label, *_ in sides:
            print(
                f"  {label:<10}"
                + "".join(
                    f"{_median(results[label], k):>11,.0f}"
                    for k in ("iteration", "sampling", "learning")
                )
            )
        for label, *_ in sides if args.baseline else ():
            if label == "baseline":
                continue
            print(
                f"  {label + '/base':<10}"
                + "".join(
                    f"{_median(results[label], k) / _median(results['baseline'], k):>11.2f}"
                    for k in ("iteration", "sampling", "learning")
                ),
                flush=True,
            )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
