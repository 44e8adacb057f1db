"""The `abmapper` command line: train, evaluate, render, compare, export, bound; list scenarios.

    abmapper evaluate --policy lra_star --scenario crowded_1 --episodes 100
    abmapper render --policy lra_star --scenario crowded_3 --out episode.gif
    abmapper scenarios
    abmapper train tuned.yaml --stop-iters 10 [--resume]
    abmapper train tuned.yaml --address auto --num-env-runners 8   # join a running Ray cluster
    abmapper compare --methods mapper,abmapper --envs crowded_1 --seeds 0 1 2 --budget 200000
    abmapper export CHECKPOINT policy.onnx
    abmapper bound --scenario crowded_1 crowded_2 --episodes 20 --json bound.jsonl

Environment settings beyond the scenario go in `--set key=value` (values parsed as YAML, so
`--set num_agents=20 --set rewards={scale: 0.1}` work). Every setting is validated before the
first episode, and an error names the field and what is allowed.

Longer than 700 lines on purpose: it is one concept, the argparse tree of seven commands, each
command's parser beside its short body (argument checks, then one call into the module that does
the work: `tuned_yaml.run`, `evaluation`, `comparison`, `export`, `hindsight`). Splitting it per
command would split the shared pieces (`--set` parsing, the policy flags, `--json` streaming)
across modules that each import the others; the range and output checks already live in
`cli_checks`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import yaml

from rllib_abmapper.cli_checks import (
    check_output_dir,
    check_output_file,
    check_output_files,
    int_range,
)
from rllib_abmapper.env.config import SCENARIOS, ConfigError, make_env_config
from rllib_abmapper.env.episode_sampling import SAMPLING_KEY, refuse_sampling
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.rendering import render_ascii, write_gif
from rllib_abmapper.evaluation import FrameRecorder, RandomPolicy, evaluate, run_episode
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.policies.precision import PRECISIONS
from rllib_abmapper.policies.shielding import SHIELDS

POLICIES = ("lra_star", "lra_star_no_yield", "random")
#: Largest `--cell-px`: a crowded map at 32 px a cell is already a 1280 x 1280 frame.
MAX_CELL_PX = 32
#: Largest `--seed`: it also seeds the policy's torch generator, which takes 64 bits at most.
MAX_SEED = 2**32 - 1
#: Said by `--help` of every command that opens a checkpoint.
PICKLE_NOTE = (
    "RLlib checkpoints are pickles: opening one runs the code it names. Evaluate, render and "
    "export only checkpoints you trust."
)


def _make_policy(args: argparse.Namespace) -> Any:
    """The policy named by `--policy`, or the actor of a `CHECKPOINT` or `--exported` file.

    Raises:
        ConfigError: `--policy` given with a checkpoint or file, a learned policy's flags
            without one, or a `--shield` the policy cannot take (any would be ignored).
    """
    _check_policy_args(args)
    name, seed, shield = args.policy, args.seed, args.shield
    if getattr(args, "checkpoint", None):
        from rllib_abmapper.policies.checkpoint import CheckpointPolicy

        return CheckpointPolicy(
            args.checkpoint,
            greedy=bool(args.greedy),
            seed=seed,
            shield=shield or "none",
            precision=getattr(args, "precision", None) or "fp32",
        )
    if args.exported:
        from rllib_abmapper.policies.exported import ExportedPolicy

        return ExportedPolicy(
            args.exported, greedy=bool(args.greedy), seed=seed, shield=shield or "none"
        )
    priority, reroute = getattr(args, "shield_priority", "slack"), getattr(args, "reroute_after", 0)
    if name == "lra_star" and (priority == "stuck" or reroute):
        from rllib_abmapper.policies.guided_pibt import GuidedPIBTPolicy

        return GuidedPIBTPolicy(priority=priority, reroute_after=reroute)
    if name == "lra_star":
        return LRAStarPolicy(seed=seed, shield=shield or "yield")
    if name == "lra_star_no_yield":
        return LRAStarPolicy(yield_to_priority=False, seed=seed)
    return RandomPolicy(seed=seed)


def _check_policy_args(args: argparse.Namespace) -> None:
    """Refuses flags the chosen policy would ignore; fills `--policy`'s default and `--shield`."""
    if args.yield_conflicts:
        if args.shield not in (None, "yield"):
            raise ConfigError(
                f"--yield-conflicts is --shield yield; it cannot go with --shield {args.shield}"
            )
        args.shield = "yield"
    learned = args.checkpoint or args.exported
    if args.checkpoint and args.exported:
        raise ConfigError(
            f"--exported {args.exported}: CHECKPOINT {args.checkpoint} acts already (drop one)"
        )
    if learned and args.policy is not None:
        what = f"CHECKPOINT {args.checkpoint}" if args.checkpoint else f"--exported {learned}"
        raise ConfigError(
            f"--policy {args.policy}: {what} acts; --policy picks a classical policy when no "
            "CHECKPOINT or --exported is given (drop one of them)"
        )
    if not learned and args.greedy is not None:
        flag = "--greedy" if args.greedy else "--sample"
        raise ConfigError(
            f"{flag}: for a CHECKPOINT or --exported only; without one, --policy picks a "
            f"classical policy ({', '.join(POLICIES)}; lra_star yields by itself)"
        )
    precision = getattr(args, "precision", None)
    if precision not in (None, "fp32") and not args.checkpoint:
        raise ConfigError(
            f"--precision {precision}: for a CHECKPOINT only (an --exported actor and the "
            "classical policies run in their own precision)"
        )
    args.policy = None if learned else args.policy or "lra_star"
    reroute = getattr(args, "reroute_after", 0)
    if reroute < 0:
        raise ConfigError(f"--reroute-after: must be >= 0 (0: off), got {reroute}")
    for flag, used in (
        ("--shield-priority stuck", getattr(args, "shield_priority", "slack") == "stuck"),
        (f"--reroute-after {reroute}", reroute > 0),
    ):
        if used and (args.shield != "pibt" or args.policy != "lra_star"):
            raise ConfigError(
                f"{flag}: for --policy lra_star --shield pibt only (got "
                f"{'a learned policy' if learned else '--policy ' + args.policy}, --shield "
                f"{args.shield or 'its default'})"
            )
    if args.shield not in (None, "none") and args.policy in ("lra_star_no_yield", "random"):
        fix = "--policy lra_star" if args.policy == "lra_star_no_yield" else "a CHECKPOINT"
        raise ConfigError(
            f"--shield {args.shield}: --policy {args.policy} takes no shield; allowed with "
            f"lra_star, a CHECKPOINT or --exported (e.g. {fix} --shield {args.shield})"
        )


def _key_values(items: list[str] | None, flag: str, nested: bool = False) -> dict[str, Any]:
    """`KEY=VALUE` arguments as a dict, each value parsed as YAML (`3`, `true`, `[1, 2]`).

    Args:
        items: the arguments, in command-line order (a later one wins).
        flag: the option's name, for messages.
        nested: dotted keys become nested dicts (`rewards.scale=0.1` gives
            `{"rewards": {"scale": 0.1}}`, merged with `rewards={move: -0.1}`); otherwise the
            dotted key is kept as one key (`compare --config` sets it in the tuned config).

    Raises:
        ConfigError: an item is not `KEY=VALUE`, a key part is empty, a value is not YAML, or a
            dotted key goes through a value that is not a mapping.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not all(p.strip() for p in key.split(".")):
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE (KEY may be dotted: a.b=1)")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as err:
            problem = str(err).splitlines()[0]
            raise ConfigError(f"{flag} {item!r}: the value is not YAML ({problem})") from None
        if not nested:
            out[key] = value
            continue
        *parents, last = [p.strip() for p in key.split(".")]
        node = out
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                where = ".".join(parents[: i + 1])
                raise ConfigError(f"{flag} {item!r}: {where} is {child!r}, not a mapping")
            node = child
        if isinstance(value, dict) and isinstance(node.get(last), dict):
            value = {**node[last], **value}
        node[last] = value
    return out


def _env_config(args: argparse.Namespace) -> dict[str, Any]:
    raw: dict[str, Any] = {"scenario": args.scenario, **_key_values(args.set, "--set", True)}
    make_env_config(raw)  # fail here, with the field named, before any episode
    _refuse_sampling(raw, args.command)
    return raw


def _refuse_sampling(env_config: dict[str, Any], command: str) -> None:
    """Refuses `--set episode_sampling=...`: `command` plays one setting (`refuse_sampling`)."""
    refuse_sampling(
        env_config,
        f"--set {SAMPLING_KEY}",
        f"abmapper {command}",
        "e.g. --set num_agents=35 --set map_generator=maze (values the spec draws from)",
    )


def _add_env_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="crowded_1", choices=sorted(SCENARIOS))
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override an env_config field"
    )
    p.add_argument(
        "--policy",
        choices=POLICIES,
        help="without CHECKPOINT: the classical policy to run (lra_star)",
    )
    p.add_argument(
        "--seed",
        type=int_range(0, MAX_SEED),
        default=0,
        help=f"episode k uses seed SEED + k (0 to {MAX_SEED})",
    )


def _add_checkpoint_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "checkpoint",
        nargs="?",
        help="a checkpoint (or trial/experiment folder: its newest complete checkpoint) of "
        "`abmapper train`; without it, --policy picks a classical policy",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--greedy", action="store_true", help="each agent's most likely action")
    mode.add_argument(
        "--sample", dest="greedy", action="store_false", help="sample actions (default)"
    )
    p.set_defaults(greedy=None)  # None: neither flag given (sampled)
    p.add_argument(
        "--exported",
        metavar="FILE",
        help="act with an actor file of `abmapper export` (.onnx or .pt) instead of a CHECKPOINT",
    )
    p.add_argument(
        "--shield",
        choices=SHIELDS,
        help="what settles the team's conflicts before the world moves: none (a learned "
        "policy's default), yield (a random priority lets one go, the others stay; lra_star's "
        "default) or pibt (PIBT with the policy's preferences and slack priorities)",
    )
    p.add_argument(
        "--shield-priority",
        choices=("slack", "stuck"),
        default="slack",
        help="who chooses first in the pibt shield: slack (least slack first; default) or "
        "stuck (slack, raised for agents whose route has not got shorter for 8 steps; "
        "lra_star only)",
    )
    p.add_argument(
        "--reroute-after",
        type=int,
        default=0,
        metavar="K",
        help="lra_star with --shield pibt: an agent whose every shorter move is into an "
        "obstacle that has stood there K steps or more goes around it (0: off, the default)",
    )
    p.add_argument(
        "--yield-conflicts",
        action="store_true",
        help="an alias of --shield yield",
    )


def _json_safe(value: Any) -> Any:
    """`value` with every non-finite float as None: strict JSON has no NaN or Infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


class _JsonLines:
    """`--json FILE`: one JSON object per line, each written and flushed as it comes.

    Line 1 `{"evaluate": {...}}` (what ran), then one `{"episode": k, "seed": s, ...metrics}`
    per episode as it ends (in the order they end), last `{"summary": {...}, ...}`. A crash
    keeps every finished episode; NaN (no arrival yet, one episode) is written as null.
    """

    def __init__(self, path: str, header: dict[str, Any], command: str = "evaluate"):
        self.file = open(path, "w")  # noqa: SIM115 (closed in close())
        self.write({command: header})

    def write(self, record: dict[str, Any]) -> None:
        self.file.write(json.dumps(_json_safe(record), allow_nan=False) + "\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Runs the evaluation and prints its summary (and streams it to `--json`)."""
    check_output_files({"--json": args.json, "--gif": args.gif})
    env_config = _env_config(args)
    policy = _make_policy(args)
    label = f"policy {args.policy}" + (f" (shield {args.shield})" if args.shield else "")
    if getattr(args, "shield_priority", "slack") == "stuck":
        label = label[:-1] + ", stuck priority)"
    if getattr(args, "reroute_after", 0):
        label = label[:-1] + f", re-route after {args.reroute_after})"
    if args.checkpoint or args.exported:
        shield = {None: "", "none": "", "yield": ", yielding"}.get(args.shield, ", pibt shield")
        label = (
            f"{'checkpoint ' + args.checkpoint if args.checkpoint else 'exported ' + args.exported}"
            f" ({'greedy' if args.greedy else 'sampled'} actions{shield}"
            f"{', bf16' if args.precision == 'bf16' else ''})"
        )
    out = on_episode = None
    if args.json:
        header = {"policy": label, "scenario": args.scenario, "env_config": env_config}
        header.update(seed=args.seed, episodes=args.episodes)
        out = _JsonLines(args.json, header)

        def on_episode(k: int, metrics: dict[str, float]) -> None:
            out.write({"episode": k, "seed": args.seed + k, **metrics})

    try:
        report = evaluate(
            env_config,
            policy,
            args.episodes,
            args.seed,
            batch_size=args.batch_size,
            workers=args.workers,
            on_episode=on_episode,
        )
        if out is not None:
            out.write(
                {
                    "summary": report.summary(),
                    "episodes": len(report.episodes),
                    "agent_steps": report.agent_steps,
                    "seconds": report.seconds,
                }
            )
    finally:
        if out is not None:
            out.close()
    print(f"{label} on {args.scenario} ({env_config})")
    print(report.format())
    # "speed", not "throughput": lifelong tasks report throughput as goals per step.
    print(f"speed: {report.agent_steps / max(report.seconds, 1e-9):,.0f} agent-steps/s")
    if args.gif:
        _render(env_config, policy, args.seed, args.gif, args.cell_px)
    return 0


def _render(env_config: dict[str, Any], policy: Any, seed: int, out: str, cell_px: int) -> None:
    world = GridWorld(env_config)
    recorder = FrameRecorder(cell_px=cell_px)
    metrics, _ = run_episode(world, policy, seed, on_step=recorder)
    write_gif(recorder.frames, out)
    score = (
        f"throughput {metrics['throughput']:.3f} goals/step"
        if "throughput" in metrics
        else f"success rate {metrics['success_rate']:.3f}"
    )
    print(f"wrote {out}: {len(recorder.frames)} frames, {score}")


def cmd_render(args: argparse.Namespace) -> int:
    """Writes a GIF of one episode, or prints its first frame as ASCII."""
    env_config = _env_config(args)
    if args.ascii:
        world = GridWorld(env_config)
        world.reset(seed=args.seed)
        print(
            render_ascii(
                world.grid_map.obstacles,
                world.positions,
                world.goal_positions,
                world.status,
                world.obstacle_positions,
            )
        )
        return 0
    check_output_file(args.out, "--out")
    _render(env_config, _make_policy(args), args.seed, args.out, args.cell_px)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Prints the scenario presets."""
    del args
    for name in SCENARIOS:
        cfg = make_env_config({"scenario": name})
        print(
            f"{name:<12} {cfg.num_agents:>4} agents  {cfg.map_height}x{cfg.map_width} "
            f"{cfg.map_generator:<9} density {cfg.obstacle_density:.4f}  "
            f"{cfg.num_dynamic_obstacles} dynamic obstacles  z={cfg.z_neighbours}  "
            f"starts: {cfg.start_placement}"
        )
    return 0


#: Exit code of an interrupted `abmapper train` (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


def _resume_command(args: argparse.Namespace, storage: str) -> str:
    """The `abmapper train ... --resume` line that continues this run, with its options."""
    parts = ["abmapper", "train", os.path.abspath(args.file), "--storage-path", storage]
    for flag, value in (
        ("--experiment", args.experiment),
        ("--address", args.address),
        ("--runtime-env", args.runtime_env),
        ("--num-cpus", args.num_cpus),
        ("--num-env-runners", args.num_env_runners),
        ("--num-samples", args.num_samples),
        ("--stop-iters", args.stop_iters),
        ("--stop-timesteps", args.stop_timesteps),
    ):
        if value is not None:
            parts += [flag, str(value)]
    for module in args.allow_module or []:
        parts += ["--allow-module", module]
    return shlex.join([*parts, "--resume"])


def cmd_train(args: argparse.Namespace) -> int:
    """Runs the experiments of a tuned YAML with Tune (the removed `rllib train file.yaml`).

    Everything is checked before Ray starts; a bad file raises `ConfigError` (exit code 2).

    Returns:
        0 when every trial finished, 1 when any failed, `EXIT_INTERRUPTED` (130) when the run
        was interrupted (Ctrl-C): it then prints the `--resume` line that continues it.
    """
    from rllib_abmapper import final_evaluation, tuned_yaml
    from rllib_abmapper.cluster import parse_runtime_env, start_ray

    if args.address and args.num_cpus is not None:
        raise ConfigError("--num-cpus starts a local Ray; it cannot be combined with --address")
    runtime_env = parse_runtime_env(args.runtime_env)
    experiments = tuned_yaml.load_experiments(args.file, allow_modules=args.allow_module or ())
    if args.experiment:
        names = [e.name for e in experiments]
        experiments = [e for e in experiments if e.name == args.experiment]
        if not experiments:
            raise ConfigError(
                f"{args.file}: no experiment {args.experiment!r}; it has: {', '.join(names)}"
            )
    experiments = [
        tuned_yaml.with_overrides(
            e,
            num_env_runners=args.num_env_runners,
            stop_iters=args.stop_iters,
            stop_timesteps=args.stop_timesteps,
            num_samples=args.num_samples,
        )
        for e in experiments
    ]
    # RLlib's own config checks and the CPUs each trial needs, still before Ray starts.
    local_cpus = None if args.address else (args.num_cpus or os.cpu_count() or 1)
    needs = [tuned_yaml.check_trials(exp, num_cpus=local_cpus) for exp in experiments]
    storage = str(check_output_dir(args.storage_path, "--storage-path").absolute())

    import ray

    # Joining a cluster, workers on other machines import the driver's copy of the plugin.
    start_ray(args.address, args.num_cpus, runtime_env)
    if args.address:
        print(
            f"abmapper: joined the Ray cluster at {args.address}: {len(ray.nodes())} node(s), "
            f"{ray.cluster_resources().get('CPU', 0):g} CPUs; the plugin ships to its workers",
            file=sys.stderr,
        )
    failed = unfinished = 0
    try:
        have = ray.cluster_resources().get("CPU", 0.0)
        for exp, need in zip(experiments, needs, strict=True):
            if need.get("CPU", 0.0) > have:
                print(
                    f"abmapper: warning: {exp.name}: a trial needs {need['CPU']:g} CPUs, the "
                    f"cluster has {have:g} now; its trials wait until it grows",
                    file=sys.stderr,
                )
        for exp in experiments:
            results = tuned_yaml.run_experiment(exp, storage, resume=args.resume)
            text, errors = tuned_yaml.summarize(exp, results)
            print(text, flush=True)
            failed += errors
            unfinished += tuned_yaml.unfinished_trials(results)
            if unfinished:
                break  # Ctrl-C stops Tune, which returns; the next experiments wait too
    except KeyboardInterrupt:  # a second Ctrl-C, while Tune saves or shuts down
        unfinished += 1
    finally:
        ray.shutdown()
    if unfinished:
        print(
            "abmapper: interrupted; the checkpoints and results so far are saved. Continue "
            f"with:\n  {_resume_command(args, storage)}",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_INTERRUPTED
    final_evaluation.run_final_evaluations(experiments, storage, trained=not failed)
    return 1 if failed else 0


def cmd_compare(args: argparse.Namespace) -> int:
    """Trains and evaluates methods x envs x seeds (`rllib_abmapper.comparison`).

    Returns:
        0 when every run has its result, 1 when any failed.
    """
    from rllib_abmapper import comparison

    held_out = comparison.HeldOut(
        map_seeds=tuple(args.eval_map_seeds),
        episodes=args.eval_episodes,
        seed=args.eval_seed,
        actions=tuple(args.eval_actions),
    )
    if args.address and args.num_cpus is not None:
        raise ConfigError("--num-cpus starts a local Ray; it cannot be combined with --address")
    failed = comparison.compare(
        args.methods,
        args.envs,
        args.seeds,
        args.budget,
        args.out,
        budget_unit=args.budget_unit,
        held_out=held_out,
        learners=args.learners,
        tuned_dir=args.tuned_dir,
        address=args.address,
        num_cpus=args.num_cpus,
        overrides=_key_values(args.config, "--config"),
    )
    return 1 if failed else 0


def _add_compare_parser(sub: Any) -> None:
    from rllib_abmapper.comparison import ENVS, LEARNERS, METHODS, PAPER_ENVS, HeldOut

    cp = sub.add_parser(
        "compare",
        help="train and evaluate methods x envs x seeds under one budget; table, curves, CSV",
        description="The paper's comparison: every method on every env and seed, the same "
        "budget each, through Ray Tune; writes OUT/table.md, OUT/curves.png, OUT/runs.csv. "
        "Rerunning with the same --out skips finished runs.",
    )
    cp.add_argument(
        "--methods", nargs="+", default=list(METHODS), help=f"of {', '.join(METHODS)} (all)"
    )
    cp.add_argument(
        "--envs", nargs="+", default=list(PAPER_ENVS), help=f"of {', '.join(ENVS)} (the paper's 4)"
    )
    cp.add_argument("--seeds", nargs="+", default=["0", "1", "2"], help="ints (0 1 2)")
    cp.add_argument("--budget", type=int, required=True, help="per run, in --budget-unit")
    cp.add_argument("--budget-unit", default="env_steps", choices=["env_steps", "episodes"])
    cp.add_argument("--out", default="compare_results", help="output and resume folder")
    cp.add_argument(
        "--learners",
        nargs="+",
        default=["tuned"],
        help=f"of {', '.join(LEARNERS)}: tuned keeps each YAML's loss; actor_critic (the "
        "papers' learners) and ppo (AB-Mapper's) set it in every run (tuned)",
    )
    default = HeldOut()
    cp.add_argument(
        "--eval-map-seeds",
        nargs="+",
        type=int,
        default=list(default.map_seeds),
        help="held-out generated maps, none of them a training map "
        f"({' '.join(map(str, default.map_seeds))})",
    )
    cp.add_argument(
        "--eval-episodes", type=int, default=default.episodes, help="episodes per held-out map"
    )
    cp.add_argument(
        "--eval-seed", type=int, default=default.seed, help="world seed of episode 0 of each map"
    )
    cp.add_argument(
        "--eval-actions",
        nargs="+",
        default=list(default.actions),
        help="greedy and/or sampled actions of the learned policies (both)",
    )
    cp.add_argument("--tuned-dir", help="folder of <method>/<env>.yaml (the repo's tuned_examples)")
    cp.add_argument(
        "--config",
        action="append",
        metavar="KEY=VALUE",
        help="set a dotted config key in every run, e.g. model_config.mask_blocked_moves=none",
    )
    cp.add_argument("--address", help="join this Ray cluster instead of starting one")
    cp.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all)")
    cp.set_defaults(func=cmd_compare)


def cmd_export(args: argparse.Namespace) -> int:
    """Exports the actor of a checkpoint to ONNX or TorchScript and checks it against the module."""
    from rllib_abmapper.checkpoints import load_module
    from rllib_abmapper.export import FORMATS, check_export, check_sizes, export_actor

    check_output_file(args.out, "OUT", FORMATS)
    module, module_dir = load_module(args.checkpoint)
    info = export_actor(module, args.out)
    n = "N" if info["team_size"] == "any" else info["team_size"]
    team = (
        f"N any team size >= 1 (trained with {info['trained_num_agents']})"
        if n == "N"
        else "one network per agent: this team size only"
    )
    print(
        f"wrote {args.out} ({info['format']}) from {module_dir}: inputs grid "
        f"(B, {n}, {', '.join(map(str, info['window_shape']))}), vector (B, {n}, "
        f"{info['vector_dim']}), positions (B, {n}, 2), alive (B, {n}); outputs logits "
        f"(B, {n}, {info['num_actions']}), actions (B, {n}); {team}"
    )
    mismatches, diff = check_export(module, args.out)
    sizes = check_sizes(module)
    print(
        f"checked against the RLlib module on 16 team observations at "
        f"{', '.join(map(str, sizes))} agents: {mismatches} greedy actions differ, largest "
        f"logit difference {diff:.2e}"
    )
    return 1 if mismatches else 0


def cmd_bound(args: argparse.Namespace) -> int:
    """Prints the hindsight bound, the prioritized reference and LRA* per scenario (`hindsight`).

    Every world is built first, so a bad `--set` or map fails before the first episode.
    """
    from rllib_abmapper.hindsight.runs import HindsightRunner, format_summary, summarize

    check_output_files({"--json": args.json})
    sets = _key_values(args.set, "--set", True)
    if args.map_seeds and "map_seed" in sets:
        raise ConfigError("--map-seeds: map_seed is also given with --set; give one of them")
    if sets.get("tasks") == "lifelong":
        raise ConfigError(
            "--set tasks: the bound is one of one-shot success rates; allowed: one_shot "
            "(abmapper evaluate --set tasks=lifelong measures throughput)"
        )
    _refuse_sampling(sets, "bound")
    maps = args.map_seeds or [None]
    runners = {
        (scenario, m): HindsightRunner(
            {"scenario": scenario, **sets, **({} if m is None else {"map_seed": m})}
        )
        for scenario in args.scenario
        for m in maps
    }
    out = None
    if args.json:
        header = {"scenarios": args.scenario, "map_seeds": args.map_seeds, "env_config": sets}
        header.update(seed=args.seed, episodes=args.episodes, policy="lra_star")
        out = _JsonLines(args.json, header, command="bound")
    try:
        for scenario in args.scenario:
            rows = []
            for m in maps:
                for k in range(args.episodes):
                    row = runners[scenario, m].episode(args.seed + k)
                    rows.append(row)
                    if out is not None:
                        where = {"scenario": scenario, "map_seed": m, "episode": k}
                        out.write({**where, "seed": args.seed + k, **row})
            summary = summarize(rows)
            if out is not None:
                out.write({"summary": summary, "scenario": scenario, "episodes": len(rows)})
            name = scenario if args.map_seeds is None else f"{scenario}, map_seed {args.map_seeds}"
            print(format_summary(name, summary), flush=True)
    finally:
        if out is not None:
            out.close()
    return 0


def _add_bound_parser(sub: Any) -> None:
    bd = sub.add_parser(
        "bound",
        help="the hindsight bound and a prioritized reference beside LRA* on the same episodes",
        description="Plays each episode with LRA* (yielding) and records the dynamic obstacles; "
        "then each agent alone against them (the hindsight bound) and all agents planned one "
        "after the other (the prioritized reference). Both are estimates: the obstacles react "
        "to the agents. See docs/reference.md.",
    )
    bd.add_argument(
        "--scenario",
        nargs="+",
        default=["crowded_1"],
        choices=sorted(SCENARIOS),
        metavar="S",
        help=f"one table each, of {', '.join(sorted(SCENARIOS))} (crowded_1)",
    )
    bd.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override an env_config field"
    )
    bd.add_argument("--episodes", type=int_range(1), default=100, help="episodes per map (>= 1)")
    bd.add_argument(
        "--seed",
        type=int_range(0, MAX_SEED),
        default=0,
        help=f"episode k uses seed SEED + k (0 to {MAX_SEED})",
    )
    bd.add_argument(
        "--map-seeds",
        nargs="+",
        type=int_range(0, MAX_SEED),
        metavar="M",
        help="play the episodes on each of these maps (map_seed), pooled per scenario",
    )
    bd.add_argument(
        "--json",
        metavar="FILE",
        help="stream JSON lines: a header, each episode as it ends, each scenario's summary",
    )
    bd.set_defaults(func=cmd_bound)


CELL_PX_HELP = f"pixels per grid cell, 1 to {MAX_CELL_PX} (8)"


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line, `abmapper: argument --flag: ...` (exit code 2).

    Subcommand parsers are of the same class (`add_subparsers` copies it), so every command's
    usage errors take the path of every other bad input.
    """

    def error(self, message: str) -> NoReturn:
        raise ConfigError(message)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `abmapper`."""
    parser = _Parser(prog="abmapper", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("evaluate", help="evaluate a policy over many episodes", epilog=PICKLE_NOTE)
    _add_checkpoint_args(ev)
    _add_env_args(ev)
    ev.add_argument("--episodes", type=int_range(1), default=100, help="episodes (>= 1)")
    ev.add_argument(
        "--json",
        metavar="FILE",
        help="stream the results here as JSON lines: a header, each episode as it ends, "
        "the summary last",
    )
    ev.add_argument(
        "--workers", type=int_range(1), default=1, help="processes to spread the episodes over (1)"
    )
    ev.add_argument(
        "--batch-size",
        type=int_range(1),
        default=16,
        help="worlds stepped side by side per process, one policy call per step for all (16)",
    )
    ev.add_argument(
        "--precision",
        choices=PRECISIONS,
        help="a CHECKPOINT's actor: fp32 (default: the module's actions) or bf16 (its "
        "encoder's first layer in bfloat16: faster only on CPUs with AMX, 2x slower without "
        "(measured on an AVX2 CPU); actions not identical to fp32's)",
    )
    ev.add_argument("--gif", help="also write a GIF of the first episode here")
    ev.add_argument("--cell-px", type=int_range(1, MAX_CELL_PX), default=8, help=CELL_PX_HELP)
    ev.set_defaults(func=cmd_evaluate)

    rd = sub.add_parser("render", help="write a GIF of one episode", epilog=PICKLE_NOTE)
    _add_checkpoint_args(rd)
    _add_env_args(rd)
    rd.add_argument("--out", default="episode.gif", help="the GIF to write (episode.gif)")
    rd.add_argument("--cell-px", type=int_range(1, MAX_CELL_PX), default=8, help=CELL_PX_HELP)
    rd.add_argument("--ascii", action="store_true", help="print the first frame as text instead")
    rd.set_defaults(func=cmd_render)

    sc = sub.add_parser("scenarios", help="list the scenario presets")
    sc.set_defaults(func=cmd_scenarios)

    tr = sub.add_parser(
        "train",
        help="run a tuned YAML with Tune (replaces the removed `rllib train file.yaml`)",
        description="Runs every experiment of a tuned YAML (run:, env:, stop:, config:, ...) "
        "with Tune, after checking the whole file. See rllib_abmapper/tuned_yaml/.",
    )
    tr.add_argument("file", help="the tuned YAML")
    tr.add_argument("--experiment", help="run only this experiment of the file")
    tr.add_argument(
        "--allow-module",
        action="append",
        metavar="MOD",
        help="let the YAML name classes (type: MOD.Class, callbacks, MOD:EnvId) from module "
        "MOD too; without it only rllib_abmapper.* and ray.* are imported. Importing runs "
        "the module's code: allow only modules you trust",
    )
    tr.add_argument(
        "--address", help="join this Ray cluster (auto or HOST:PORT) instead of starting one"
    )
    tr.add_argument(
        "--runtime-env",
        metavar="YAML_OR_FILE",
        help="Ray runtime_env for the workers, inline ({working_dir: ., env_vars: {A: '1'}}) "
        "or a .yaml/.json file; with --address the plugin itself is added to py_modules",
    )
    tr.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all)")
    tr.add_argument("--num-env-runners", type=int, help="override config.num_env_runners")
    tr.add_argument("--num-samples", type=int, help="override num_samples (Tune samples)")
    tr.add_argument("--stop-iters", type=int, help="override stop.training_iteration")
    tr.add_argument(
        "--stop-timesteps", type=int, help="override stop.num_env_steps_sampled_lifetime"
    )
    tr.add_argument(
        "--storage-path",
        default="~/ray_results",
        help="results and checkpoints go to STORAGE_PATH/EXPERIMENT (default ~/ray_results)",
    )
    tr.add_argument(
        "--resume",
        action="store_true",
        help="continue STORAGE_PATH/EXPERIMENT from its last checkpoints: unfinished and "
        "failed trials, and finished ones short of the (new) stop criteria; trials keep the "
        "configs stored with the run",
    )
    tr.set_defaults(func=cmd_train)
    _add_compare_parser(sub)
    _add_bound_parser(sub)

    ex = sub.add_parser(
        "export",
        help="export a trained actor to ONNX (.onnx) or TorchScript (.pt) for inference",
        epilog=PICKLE_NOTE,
    )
    ex.add_argument(
        "checkpoint",
        help="a checkpoint (or trial/experiment folder: its newest complete checkpoint) of "
        "`abmapper train`",
    )
    ex.add_argument("out", help="output file: .onnx (onnxruntime) or .pt (torch.jit.load)")
    ex.set_defaults(func=cmd_export)
    return parser


def run_command(command: Callable[[], int]) -> int:
    """Runs one command of a console script (`abmapper`, `rllib`) and returns its exit code.

    Bad input is one line `abmapper: ...` (exit code 2); a reader that left early is no error
    message either (exit code 1).
    """
    try:
        return int(command())
    except ConfigError as err:
        print(f"abmapper: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader left (`abmapper evaluate ... | head -3`): no traceback, and none again when
        # Python flushes stdout at exit (the recipe of Python's `signal` docs).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `abmapper` console script."""

    def command() -> int:
        args = build_parser().parse_args(argv)
        return int(args.func(args))

    return run_command(command)


if __name__ == "__main__":
    sys.exit(main())
