"""Episode roll-outs of a policy on the core world, and their metrics with confidence intervals.

Learned and classical policies go through the same loop and the same seeds, so their numbers are
comparable: episode `k` of an evaluation with seed `s` is always the world reset with seed
`s + k`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from rllib_abmapper.env.config import EnvConfig
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.rendering import render_rgb

#: Metrics reported with a mean and a 95% interval over episodes.
REPORTED = ("success_rate", "collision_rate", "extra_time", "makespan", "sum_of_costs")


class Policy(Protocol):
    """Anything that maps the world's current state to `(N,)` actions."""

    def act(self, world: GridWorld) -> np.ndarray:
        """Actions of all agents for the current step."""
        ...


class RandomPolicy:
    """Uniformly random actions: the floor."""

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def act(self, world: GridWorld) -> np.ndarray:
        """`(N,)` random actions."""
        return self.rng.integers(0, world.num_actions, world.num_agents)


@dataclass
class EvaluationReport:
    """Per-episode metrics of an evaluation and their summary.

    Attributes:
        episodes: one `GridWorld.metrics()` dict per episode.
        agent_steps: agent-steps simulated (active agents only).
        seconds: wall time of the roll-outs.
    """

    episodes: list[dict[str, float]] = field(default_factory=list)
    agent_steps: int = 0
    seconds: float = 0.0

    def summary(self) -> dict[str, dict[str, float]]:
        """`{metric: {"mean", "ci95", "n"}}`, the interval a normal approximation over episodes."""
        out = {}
        for key in REPORTED:
            values = np.array([e[key] for e in self.episodes], dtype=np.float64)
            values = values[np.isfinite(values)]
            n = values.size
            mean = float(values.mean()) if n else float("nan")
            ci = float(1.96 * values.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
            out[key] = {"mean": mean, "ci95": ci, "n": n}
        return out

    def format(self) -> str:
        """A small plain-text table of the summary."""
        lines = [f"{'metric':<16}{'mean':>10}{'95% CI':>10}"]
        for key, s in self.summary().items():
            lines.append(f"{key:<16}{s['mean']:>10.4f}{'+-' + format(s['ci95'], '.4f'):>10}")
        lines.append(
            f"{len(self.episodes)} episodes, {self.agent_steps} agent-steps in {self.seconds:.1f} s"
        )
        return "\n".join(lines)


def run_episode(
    world: GridWorld,
    policy: Policy,
    seed: int,
    on_step: Callable[[GridWorld], None] | None = None,
) -> tuple[dict[str, float], int]:
    """Plays one episode; returns its metrics and the number of active agent-steps."""
    world.reset(seed=seed)
    if on_step is not None:
        on_step(world)
    agent_steps = 0
    while not world.episode_over:
        agent_steps += int(world.active.sum())
        world.step(policy.act(world))
        if on_step is not None:
            on_step(world)
    return world.metrics(), agent_steps


def evaluate(
    env_config: Mapping[str, Any] | EnvConfig | None,
    policy: Policy,
    episodes: int = 100,
    seed: int = 0,
) -> EvaluationReport:
    """Evaluates `policy` for `episodes` episodes with seeds `seed, seed + 1, ...`."""
    import time

    world = GridWorld(env_config)
    report = EvaluationReport()
    start = time.perf_counter()
    for k in range(episodes):
        metrics, steps = run_episode(world, policy, seed + k)
        report.episodes.append(metrics)
        report.agent_steps += steps
    report.seconds = time.perf_counter() - start
    return report


class FrameRecorder:
    """An `on_step` hook of `run_episode` that keeps an RGB frame of every step in `frames`."""

    def __init__(self, cell_px: int = 8):
        self.cell_px = cell_px
        self.frames: list[np.ndarray] = []

    def __call__(self, w: GridWorld) -> None:
        """Renders the world as it is now."""
        trails = w.obstacles.trail[: w.config.trail_length]
        self.frames.append(
            render_rgb(
                w.grid_map.obstacles,
                w.positions,
                w.goal_positions,
                w.status,
                w.obstacle_positions,
                obstacle_trails=np.stack(
                    [w.grid_map.cell_rows[trails], w.grid_map.cell_cols[trails]], axis=-1
                )
                if len(trails)
                else None,
                cell_px=self.cell_px,
            )
        )
