"""The `abmapper` command line: evaluate policies, render episodes, list scenarios.

    abmapper evaluate --policy lra_star --scenario crowded_1 --episodes 100
    abmapper render --policy lra_star --scenario crowded_3 --out episode.gif
    abmapper scenarios

Environment settings beyond the scenario go in `--set key=value` (values parsed as YAML, so
`--set num_agents=20 --set rewards={scale: 0.1}` work). Every setting is validated before the
first episode, and an error names the field and what is allowed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

import yaml

from rllib_abmapper.env.config import SCENARIOS, ConfigError, make_env_config
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.rendering import render_ascii, write_gif
from rllib_abmapper.evaluation import RandomPolicy, evaluate, record_frames, run_episode
from rllib_abmapper.lra_star_policy import LRAStarPolicy

POLICIES = ("lra_star", "lra_star_no_yield", "random")


def _make_policy(name: str, seed: int) -> Any:
    if name == "lra_star":
        return LRAStarPolicy(seed=seed)
    if name == "lra_star_no_yield":
        return LRAStarPolicy(yield_to_priority=False, seed=seed)
    return RandomPolicy(seed=seed)


def _env_config(args: argparse.Namespace) -> dict[str, Any]:
    raw: dict[str, Any] = {"scenario": args.scenario}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        raw[key.strip()] = yaml.safe_load(value)
    make_env_config(raw)  # fail here, with the field named, before any episode
    return raw


def _add_env_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="crowded_1", choices=sorted(SCENARIOS))
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override an env_config field"
    )
    p.add_argument("--policy", default="lra_star", choices=POLICIES)
    p.add_argument("--seed", type=int, default=0, help="episode k uses seed SEED + k")


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Runs the evaluation and prints (or writes) its summary."""
    env_config = _env_config(args)
    report = evaluate(env_config, _make_policy(args.policy, args.seed), args.episodes, args.seed)
    print(f"policy {args.policy} on {args.scenario} ({env_config})")
    print(report.format())
    print(f"throughput: {report.agent_steps / max(report.seconds, 1e-9):,.0f} agent-steps/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": report.summary(), "episodes": report.episodes}, f, indent=1)
    if args.gif:
        _render(env_config, args.policy, args.seed, args.gif, args.cell_px)
    return 0


def _render(env_config: dict[str, Any], policy: str, seed: int, out: str, cell_px: int) -> None:
    world = GridWorld(env_config)
    hook = record_frames(world, cell_px=cell_px)
    metrics, _ = run_episode(world, _make_policy(policy, seed), seed, on_step=hook)
    write_gif(hook.frames, out)  # type: ignore[attr-defined]
    print(
        f"wrote {out}: {len(hook.frames)} frames, success rate "  # type: ignore[attr-defined]
        f"{metrics['success_rate']:.3f}"
    )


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
    _render(env_config, args.policy, args.seed, args.out, args.cell_px)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Prints the scenario presets."""
    del args
    for name, preset in SCENARIOS.items():
        cfg = make_env_config({"scenario": name})
        print(
            f"{name:<12} {cfg.num_agents:>4} agents  {cfg.map_height}x{cfg.map_width} "
            f"{cfg.map_generator:<9} density {cfg.obstacle_density:.4f}  "
            f"{cfg.num_dynamic_obstacles} dynamic obstacles  z={cfg.z_neighbours}  "
            f"starts: {cfg.start_placement}"
        )
        del preset
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `abmapper`."""
    parser = argparse.ArgumentParser(prog="abmapper", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("evaluate", help="evaluate a policy over many episodes")
    _add_env_args(ev)
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--json", help="write the summary and per-episode metrics here")
    ev.add_argument("--gif", help="also write a GIF of the first episode here")
    ev.add_argument("--cell-px", type=int, default=8)
    ev.set_defaults(func=cmd_evaluate)

    rd = sub.add_parser("render", help="write a GIF of one episode")
    _add_env_args(rd)
    rd.add_argument("--out", default="episode.gif")
    rd.add_argument("--cell-px", type=int, default=8)
    rd.add_argument("--ascii", action="store_true", help="print the first frame as text instead")
    rd.set_defaults(func=cmd_render)

    sc = sub.add_parser("scenarios", help="list the scenario presets")
    sc.set_defaults(func=cmd_scenarios)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `abmapper` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as err:
        print(f"abmapper: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
