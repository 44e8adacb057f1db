"""Where a sampled `TeamMAPFEnv`'s time goes beyond stepping: world builds, task draws, padding.

    python benchmarks/sampled_overheads.py [--seconds 12] [--low 20 --high 50]

The 30-map case of `sampled_sizes.py` (team sizes `low`-`high`, warehouse / maze / rooms x map
seeds 0-9, crowded I otherwise) with random actions for about `seconds` of this process's CPU
time, after a warm-up. Each of these is wrapped to add up its CPU time: the sampler's world
builds (`episode_sampling._build`: 930 settings, 32 kept, so most episodes build one), the task
draws (`GridWorld._sample_tasks`: each reset's, and the build's check where it runs), the
world's reset and the env's padding (`TeamMAPFEnv._padded`). Prints each as a share of the
timed CPU seconds (shares overlap: a build holds its check's task draw), agent-steps per second
and the load. Run it with `PYTHONPATH=OTHER_CHECKOUT` (from outside this checkout) to compare.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from sampled_sizes import load, measure

import rllib_abmapper
from rllib_abmapper.env import episode_sampling
from rllib_abmapper.env.episode_sampling import check_episode_sampling
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

spent: dict[str, float] = {}


def timed(owner: Any, name: str, label: str) -> None:
    """Replaces `owner.name` by a wrapper that adds its CPU seconds to `spent[label]`."""
    inner: Callable[..., Any] = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[label] = spent.get(label, 0.0) + time.process_time() - start

    setattr(owner, name, wrapper)


def main() -> None:
    """Runs the sampled env and prints the shares."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--low", type=int, default=20)
    parser.add_argument("--high", type=int, default=50)
    args = parser.parse_args()
    print(f"package: {Path(rllib_abmapper.__file__).parent}; load average before: {load()}")
    spec = {
        "num_agents": {"range": [args.low, args.high]},
        "map_generator": ["warehouse", "maze", "rooms"],
        "map_seed": {"range": [0, 9]},
    }
    config = {"scenario": "crowded_1", "seed": 0, "episode_sampling": spec}
    check_episode_sampling(config)  # every map's distance tables, as before training
    env = TeamMAPFEnv(config)
    rng = np.random.default_rng(0)
    measure([env], 1.0, rng)  # warm-up
    timed(episode_sampling, "_build", "world builds")
    timed(GridWorld, "_sample_tasks", "task draws")
    timed(GridWorld, "reset", "world resets")
    timed(TeamMAPFEnv, "_padded", "padding")
    ((steps, _, seconds),) = measure([env], args.seconds, rng)
    print(f"{steps / seconds:,.0f} agent-steps/s over {seconds:.1f} CPU s")
    for label, value in spent.items():
        print(f"  {label:<14}{100 * value / seconds:6.2f}% of the CPU time")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
