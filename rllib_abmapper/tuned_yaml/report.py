"""The end-of-run report: the best trial, the trial table and faults (`summarize`)."""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from rllib_abmapper.tuned_yaml.algorithm_config import _RLLIB_ALIASES
from rllib_abmapper.tuned_yaml.experiment import Experiment
from rllib_abmapper.tuned_yaml.progress import _restarts, _sampled_nothing, format_metrics
from rllib_abmapper.tuned_yaml.result_keys import _DEFAULT_METRIC, PROGRESS_METRICS, _flat_result
from rllib_abmapper.tuned_yaml.search_spaces import _search_leaves
from rllib_abmapper.tuned_yaml.values import _is_number


def _plain(value: Any) -> Any:
    """`value` as YAML-safe data: numpy scalars to Python numbers, other objects to their repr."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return repr(value)


def _dump(value: Any) -> str:
    return yaml.safe_dump(
        _plain(value), default_flow_style=None, sort_keys=False, width=100
    ).rstrip()


def _config_view(exp: Experiment, config: Mapping[str, Any]) -> dict[str, Any]:
    """The keys the YAML set, with the values a trial got (search spaces resolved)."""
    view: dict[str, Any] = {}
    if exp.env is not None:
        view["env"] = config.get("env", exp.env)
    for key, raw in exp.config.items():
        names = [key, f"_{key}", *(a for a, c in _RLLIB_ALIASES.items() if c == key)]
        value = next((config[n] for n in names if n in config), raw)
        if key == "policies" and isinstance(value, Mapping):
            value = list(value)
        view[key] = value
    return view


def _error_line(error: BaseException) -> str:
    """The innermost `SomeError: message` line of a (remote) error, else its last line."""
    text = str(error).strip()
    found = re.findall(r"^\s*(?:\S+ )?((?:\w+\.)*\w*(?:Error|Exception): .*)$", text, re.MULTILINE)
    if found:
        return found[-1].strip()
    lines = text.splitlines()
    return f"{type(error).__name__}: {lines[-1].strip() if lines else ''}"


def _searched_values(exp: Experiment, config: Mapping[str, Any]) -> str:
    """`actor_lr=0.0003 model_config.rnn_hidden=32`: the values a trial drew, by YAML path."""
    view = _config_view(exp, config)
    parts = []
    for path, _ in _search_leaves(exp.config):
        value: Any = view
        for step in path:
            inside = isinstance(value, Mapping) and step in value
            inside = inside or (
                isinstance(value, list) and isinstance(step, int) and step < len(value)
            )
            value = value[step] if inside else "?"
        shown = f"{value:.3g}" if isinstance(value, float) else repr(_plain(value))
        parts.append(f"{'.'.join(map(str, path))}={shown}")
    return " ".join(parts)


def _trial_table(
    exp: Experiment, reported: Sequence[tuple[Any, dict[str, Any]]], metric: str, mode: str
) -> list[str]:
    """One line per trial, best first: iterations reached, the metric, the values it drew."""

    def score(item: tuple[Any, dict[str, Any]]) -> float:
        value = item[1].get(metric)
        if not (_is_number(value) and math.isfinite(value)):
            return math.inf  # unscored trials last
        return -float(value) if mode == "max" else float(value)

    target = exp.stop.get("training_iteration")
    lines = [
        f"  trials by {metric} ({mode}), iterations reached{f' of {target:g}' if target else ''}:"
    ]
    for r, flat in sorted(reported, key=score):
        value = flat.get(metric)
        shown = f"{value:.4g}" if _is_number(value) else "-"
        lines.append(
            f"    {flat.get('trial_id', os.path.basename(r.path)):<12} "
            f"iter {flat.get('training_iteration', '?'):>4}  {shown:>10}  "
            + _searched_values(exp, r.config or {})
        )
    return lines


def unfinished_trials(results: Any) -> int:
    """How many trials of a `ResultGrid` neither finished nor failed (an interrupted run).

    Read from the experiment state Tune saved last: after Ctrl-C Tune stops its trials in
    memory, but saves them as PENDING, to be resumed.
    """
    from ray.tune import ExperimentAnalysis

    try:
        trials = ExperimentAnalysis(results.experiment_path).trials
    except (OSError, ValueError):
        return 0
    return sum(1 for t in trials if t.status not in ("TERMINATED", "ERROR"))


def _fault_summary(results: Any) -> list[str]:
    """One line per trial whose env runners failed.

    It gives the restarts and the iterations that sampled nothing (their samples are lost; the
    iterations counted all the same).
    """
    lines = []
    for r in results:
        frame = getattr(r, "metrics_dataframe", None)
        if frame is None or frame.empty:
            continue
        rows = [_flat_result(row) for row in frame.to_dict("records")]
        empty = sum(1 for row in rows if _sampled_nothing(row))
        restarts = max((_restarts(row) for row in rows), default=0)
        if empty or restarts:
            lines.append(
                f"  env runner faults in {os.path.basename(r.path)}: {restarts} restart(s); "
                f"{empty} of {len(rows)} iteration(s) sampled nothing (their samples are lost; "
                "stop on num_env_steps_sampled_lifetime to train on a sample budget)"
            )
    return lines


def summarize(exp: Experiment, results: Any) -> tuple[str, int]:
    """The end-of-run report: errors, one line per trial, the best trial's config and result.

    The trial lines (best first: iterations reached, the metric, the values the search drew)
    appear when more than one trial reported; then the best trial's config, its last result and
    checkpoint.

    The best trial is chosen by `tune_config.metric`/`mode`, else by the highest
    `env_runners/episode_return_mean`, among the trials that reported it; without that metric,
    the first trial with a result.

    Args:
        exp: the experiment.
        results: what `run_experiment` returned.

    Returns:
        `(text, number of errored trials)`.
    """
    metric = exp.tune_config.get("metric", _DEFAULT_METRIC)
    mode = exp.tune_config.get("mode", "max")
    unfinished = unfinished_trials(results)
    lines = [
        f"== {exp.name}: {len(results)} trial(s), {results.num_errors} errored"
        + (f", {unfinished} unfinished (interrupted)" if unfinished else "")
    ]
    for r in results:
        if r.error is not None:
            error_file = os.path.join(r.path, "error.txt")
            lines.append(
                f"  FAILED {os.path.basename(r.path)}: {_error_line(r.error)}"
                + (f" (traceback: {error_file})" if os.path.exists(error_file) else "")
            )
    # Trials that reported something; the best by the metric, else the first of them.
    reported = [
        (r, _flat_result(r.metrics))
        for r in results
        if r.metrics and "training_iteration" in r.metrics
    ]
    scored = [
        (r, float(f[metric]))
        for r, f in reported
        if _is_number(f.get(metric)) and math.isfinite(f[metric])
    ]
    if scored:
        pick = max if mode == "max" else min
        best = pick(scored, key=lambda rf: rf[1])[0]
        how = f"by {metric} ({mode})"
    elif reported:
        best = reported[0][0]
        how = f"the first trial; none reported {metric}"
    else:
        lines.append("  no trial reported a result")
        return "\n".join(lines), results.num_errors
    if len(reported) > 1:
        lines += _trial_table(exp, reported, metric, mode)
    metrics = best.metrics or {}
    flat = _flat_result(metrics)
    last = {k: flat[k] for k in ("training_iteration", "time_total_s") if k in flat}
    last.update({k: flat[k] for k, _, _ in PROGRESS_METRICS if k in flat})
    if metric in flat:
        last[metric] = flat[metric]
    config = _config_view(exp, best.config or {})
    lines += _fault_summary(results)
    lines += [
        f"best trial {how}: {best.path}",
        "  config:",
        "    " + _dump(config).replace("\n", "\n    "),
        f"  last result: {format_metrics(metrics)}",
        "    " + _dump(last).replace("\n", "\n    "),
        f"  checkpoint: {best.checkpoint.path if best.checkpoint else 'none'}",
    ]
    return "\n".join(lines), results.num_errors
