"""Steps the grid world with an exported actor: onnxruntime (`.onnx`) or torch.jit (`.pt`).

    abmapper export results/abmapper-debug-tiny policy.onnx
    python -m rllib_abmapper.examples.deploy_onnx policy.onnx --scenario tiny --episodes 20

Inference imports neither Ray nor torch for an `.onnx` file (a `.pt` file needs torch): the world
is the numpy core (`GridWorld`), its
observations go into the team form (`team_observation`) with a batch axis of 1, and each robot
takes the greedy action of the exported file (robots that finished get 0, which the world
ignores).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.exported_actor import ExportedActor
from rllib_abmapper.team_form import team_observation


def run_episodes(
    actor: ExportedActor, env_config: dict, episodes: int, seed: int = 0
) -> list[dict[str, float]]:
    """Plays `episodes` greedy episodes (episode k reset with `seed + k`); their metrics."""
    world = GridWorld(env_config)
    results = []
    for k in range(episodes):
        grid, vector = world.reset(seed=seed + k)
        while not world.episode_over:
            obs = {key: value[None] for key, value in team_observation(world, grid, vector).items()}
            _, actions = actor(obs)  # (1, N) greedy actions
            out = world.step(actions[0])
            grid, vector = out.grid, out.vector
        results.append(world.metrics())
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: prints the success and collision rates of the exported actor."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", help="a file written by `abmapper export` (.onnx or .pt)")
    parser.add_argument("--scenario", default="tiny")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    actor = ExportedActor(args.model)
    start = time.perf_counter()
    results = run_episodes(actor, {"scenario": args.scenario}, args.episodes, args.seed)
    seconds = time.perf_counter() - start
    success = float(np.mean([r["success_rate"] for r in results]))
    collisions = float(np.mean([r["collision_rate"] for r in results]))
    print(
        f"{args.model} on {args.scenario}: {args.episodes} episodes, success rate {success:.3f}, "
        f"collision rate {collisions:.3f} ({seconds:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
