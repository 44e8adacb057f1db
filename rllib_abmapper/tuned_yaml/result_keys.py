"""RLlib 2.60 result keys that `stop:` and `tune_config: metric:` may name, and their legacy names."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any

from rllib_abmapper.tuned_yaml.values import _hint

#: Result keys of the old API stack, and their names in RLlib 2.60. A stop criterion on a key that
#: is never reported never fires (Tune only logs a warning), so these are errors.
_LEGACY_RESULT_KEYS = {
    "timesteps_total": "num_env_steps_sampled_lifetime",
    "episode_reward_mean": "env_runners/episode_return_mean",
    "episode_reward_max": "env_runners/episode_return_max",
    "episode_reward_min": "env_runners/episode_return_min",
    "episodes_total": "env_runners/num_episodes_lifetime",
    "episode_len_mean": "env_runners/episode_len_mean",
    "sampler_results/episode_reward_mean": "env_runners/episode_return_mean",
    "env_runners/episode_reward_mean": "env_runners/episode_return_mean",
    "evaluation/episode_reward_mean": "evaluation/env_runners/episode_return_mean",
    "evaluation/sampler_results/episode_reward_mean": "evaluation/env_runners/episode_return_mean",
    "agent_timesteps_total": "env_runners/num_agent_steps_sampled_lifetime/<agent_id>",
}


#: Top-level keys of an RLlib 2.60 result, and the groups of its nested keys (for did-you-mean
#: checks of `stop` and `tune_config.metric`; other keys pass, with a warning at run time if
#: never reported).
_RESULT_KEYS = (
    "training_iteration",
    "iterations_since_restore",
    "time_total_s",
    "time_this_iter_s",
    "time_since_restore",
    "num_env_steps_sampled_lifetime",
    "num_training_step_calls_per_iteration",
)


_RESULT_GROUPS = (
    "env_runners",
    "learners",
    "evaluation",
    "timers",
    "fault_tolerance",
    "env_runner_group",
    "perf",
)


_DEFAULT_METRIC = "env_runners/episode_return_mean"


#: `(result key, label, format)` of the progress lines and the final summary.
PROGRESS_METRICS = (
    ("num_env_steps_sampled_lifetime", "env steps", "{:,.0f}"),
    ("env_runners/episode_return_mean", "return", "{:.3f}"),
    ("env_runners/success_rate", "success", "{:.3f}"),
    ("env_runners/throughput", "throughput", "{:.3f}"),  # lifelong tasks: goals per step
    ("env_runners/collision_rate", "collisions", "{:.4f}"),
)


def _check_result_key(key: str, where: str, errors: list[str]) -> None:
    if key in _LEGACY_RESULT_KEYS:
        errors.append(
            f"{where}: {key!r} is an old API stack result key that RLlib 2.60 no longer "
            f"reports; use {_LEGACY_RESULT_KEYS[key]!r}"
        )
        return
    head = key.split("/", 1)[0]
    known = _RESULT_KEYS if "/" not in key else _RESULT_GROUPS
    if head not in known and difflib.get_close_matches(head, list(known), n=1, cutoff=0.8):
        errors.append(
            f"{where}: {key!r} is not a result key RLlib reports{_hint(head, known)} "
            f"Top-level keys: {', '.join(_RESULT_KEYS)}; groups: {', '.join(_RESULT_GROUPS)}"
        )


def _flat_result(result: Mapping[str, Any]) -> dict[str, Any]:
    from ray.tune.utils import flatten_dict

    return flatten_dict(dict(result), delimiter="/")
