"""RLlib callbacks: the MAPF metrics of every finished episode, and one torch thread per process.

The team and per-agent envs put `GridWorld.metrics()` into the last step's infos
(`episode_metrics`). Logged per EnvRunner with a window of 100 episodes (the paper's "success
rate over the last 100 episodes"), they reach results as `env_runners/success_rate`,
`env_runners/collision_rate`, `env_runners/extra_time`, ... and Tune's CSV/TensorBoard logs;
lifelong episodes (`tasks: lifelong`) give `env_runners/throughput` and `goals_per_agent` instead
of the one-shot metrics.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.utils.annotations import override

from rllib_abmapper.team_form import EPISODE_METRICS

#: Episode metrics logged to RLlib's results (the last two of lifelong tasks only).
LOGGED_METRICS = (
    "success_rate",
    "collision_rate",
    "extra_time",
    "makespan",
    "sum_of_costs",
    "throughput",
    "goals_per_agent",
)
WINDOW = 100


def _last_episode_metrics(episode: Any) -> dict[str, float] | None:
    infos = episode.get_infos(-1)
    if not isinstance(infos, dict):
        return None
    if EPISODE_METRICS in infos:  # single-agent style
        return infos[EPISODE_METRICS]
    for info in infos.values():  # multi-agent: {agent_id: info}
        if isinstance(info, dict) and EPISODE_METRICS in info:
            return info[EPISODE_METRICS]
    return None


class MAPFMetricsCallback(RLlibCallback):
    """Logs the episode metrics of the envs and keeps torch on one thread per process."""

    @override(RLlibCallback)
    def on_algorithm_init(
        self, *, algorithm: Any, metrics_logger: Any = None, **kwargs: Any
    ) -> None:
        # Two torch threads on two shared cores made a small CNN ~70x slower (brief, notes).
        torch.set_num_threads(1)

    @override(RLlibCallback)
    def on_environment_created(self, *, env_runner: Any, **kwargs: Any) -> None:
        torch.set_num_threads(1)

    @override(RLlibCallback)
    def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
        metrics = _last_episode_metrics(episode)
        if not metrics or metrics_logger is None:
            return
        # Robots per env step, so progress lines can report robot-steps per second.
        metrics_logger.log_value("team_size", float(metrics.get("num_agents", 0)), window=WINDOW)
        for key in LOGGED_METRICS:
            value = metrics.get(key)
            if value is not None and math.isfinite(value):
                metrics_logger.log_value(key, float(value), window=WINDOW)
