"""The one line per training iteration that `abmapper train` prints (`ProgressPrinter`).

`format_metrics` writes it, with the fault notes (restarted or silent EnvRunners).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from typing import Any

from ray.tune import Callback

from rllib_abmapper import run_recovery
from rllib_abmapper.tuned_yaml.result_keys import PROGRESS_METRICS, _flat_result
from rllib_abmapper.tuned_yaml.values import _is_number


def _agent_steps_per_s(result: Mapping[str, Any]) -> float | None:
    runners = result.get("env_runners") or {}
    steps = runners.get("num_agent_steps_sampled")
    seconds = result.get("time_this_iter_s")
    team = runners.get("team_size")
    if _is_number(team) and _is_number(runners.get("num_env_steps_sampled")):
        # One RLlib "agent" is a team of robots: count robot-steps.
        steps = runners["num_env_steps_sampled"] * team
    if isinstance(steps, Mapping):
        steps = sum(v for v in steps.values() if _is_number(v))
    if not _is_number(steps) or not _is_number(seconds) or seconds <= 0:
        return None
    rate = steps / seconds
    return rate if math.isfinite(rate) else None  # nan while the env runners are down


def _sampled_nothing(flat: Mapping[str, Any]) -> bool:
    """Whether an iteration's result says no env step was sampled (its env runners were down)."""
    steps = flat.get("env_runners/num_env_steps_sampled")
    return not (_is_number(steps) and math.isfinite(steps) and steps > 0)


def _restarts(flat: Mapping[str, Any]) -> int:
    value = flat.get("fault_tolerance/num_remote_worker_restarts")
    return int(value) if _is_number(value) and math.isfinite(value) else 0


def _fault_notes(flat: Mapping[str, Any]) -> list[str]:
    """What a progress line says about failed env runners.

    An iteration that sampled nothing still counts as an iteration (and toward
    `stop.training_iteration`), so it is said.
    """
    notes = []
    if _sampled_nothing(flat):
        notes.append("NOTHING SAMPLED (env runners down?)")
    healthy = flat.get("fault_tolerance/num_healthy_workers")
    if _restarts(flat) or _sampled_nothing(flat):
        notes.append(
            f"env runners: {healthy if _is_number(healthy) else '?'} healthy, "
            f"{_restarts(flat)} restart(s) so far"
        )
    return notes


def format_metrics(result: Mapping[str, Any]) -> str:
    """`iter 3 | env steps 512 | return -1.234 | success 0.5 | 1,234 agent-steps/s | 0.4 s/iter`.

    Args:
        result: a Tune/RLlib result dict (nested or flat).

    Returns:
        The line; metrics the result lacks are left out.
    """
    flat = _flat_result(result)
    parts = [f"iter {flat.get('training_iteration', '?')}"]
    for key, label, fmt in PROGRESS_METRICS:
        value = flat.get(key)
        if _is_number(value) and math.isfinite(value):
            parts.append(f"{label} {fmt.format(value)}")
    rate = _agent_steps_per_s(result)
    if rate is not None:
        parts.append(f"{rate:,.0f} agent-steps/s")
    parts += _fault_notes(flat)
    if _is_number(flat.get("time_this_iter_s")):
        parts.append(f"{flat['time_this_iter_s']:.2f} s/iter")
    return " | ".join(parts)


class ProgressPrinter(Callback):
    """Prints one line per trial iteration, and where checkpoints and errors went.

    Args:
        stream: where to print (default stdout).
    """

    def __init__(self, stream: Any = None):
        self.stream = stream

    def _print(self, text: str) -> None:
        print(text, file=self.stream or sys.stdout, flush=True)

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info):
        """Prints the iteration's metrics."""
        del iteration, trials, info
        self._print(f"[{trial}] {format_metrics(result)}")

    def on_checkpoint(self, iteration: int, trials: list, trial: Any, checkpoint: Any, **info):
        """Marks the checkpoint complete (`run_recovery.MARKER`) and prints its path."""
        del iteration, trials, info
        path = getattr(checkpoint, "path", None)
        if isinstance(path, str) and os.path.isdir(path):
            # Tune calls this before it registers the checkpoint: the trial's last result is
            # the one the checkpoint was taken after.
            run_recovery.write_marker(path, trial.last_result or {})
        self._print(f"[{trial}] checkpoint {path or checkpoint}")

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info):
        """Says a trial failed (the summary prints the error)."""
        del iteration, trials, info
        self._print(f"[{trial}] FAILED")

    def __getstate__(self) -> dict[str, Any]:
        return {"stream": None}  # a stream cannot be pickled into the experiment state
