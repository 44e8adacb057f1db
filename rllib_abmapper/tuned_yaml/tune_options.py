"""The Tune side of an experiment: `stop:`, `checkpoint_config:` and `tune_config:`.

`tune_config:` may name a scheduler and a searcher (`SCHEDULERS`, `SEARCH_ALGS`) as
`{type: NAME, **arguments}`; names, arguments and values are checked here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from rllib_abmapper.tuned_yaml.class_paths import _import_object
from rllib_abmapper.tuned_yaml.ranges import _FLAG, _int_at_least, _number_above, _Option
from rllib_abmapper.tuned_yaml.result_keys import _RESULT_KEYS, _check_result_key
from rllib_abmapper.tuned_yaml.values import _coerce_tree, _flatten, _is_number, _unknown

#: `checkpoint_config` keys (`tune.CheckpointConfig` fields) and their defaults here.
CHECKPOINT_DEFAULTS: dict[str, Any] = {
    "checkpoint_frequency": 10,
    "checkpoint_at_end": True,
    "num_to_keep": None,
    "checkpoint_score_attribute": None,
    "checkpoint_score_order": "max",
}


#: `tune_config` keys (the `tune.TuneConfig` fields a YAML can express).
TUNE_CONFIG_KEYS = (
    "metric",
    "mode",
    "max_concurrent_trials",
    "time_budget_s",
    "reuse_actors",
    "scheduler",
    "search_alg",
)


def _check_stop(raw: Any, where: str, errors: list[str]) -> dict[str, float]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        errors.append(f"{where}: expected a mapping of result keys to thresholds, got {raw!r}")
        return {}
    stop: dict[str, float] = {}
    for key, value in _flatten(_coerce_tree(raw)).items():
        if not _is_number(value):
            errors.append(f"{where}.{key}: expected a number, got {value!r}")
            continue
        problem = _stop_problem(key, value)
        if problem:
            errors.append(f"{where}.{key}: {problem}")
            continue
        _check_result_key(key, f"{where}.{key}", errors)
        stop[key] = value
    return stop


def _stop_problem(key: str, value: Any) -> str | None:
    """What is wrong with a stop threshold, or None.

    A counter or clock (`training_iteration`, `*_lifetime`, `time_total_s`) must be above 0,
    else the run stops after its first iteration.
    """
    counter = key in _RESULT_KEYS or key.endswith("_lifetime")
    if counter and not (_is_number(value) and math.isfinite(value) and value > 0):
        return f"expected a number > 0 (a count or seconds), got {value!r}"
    return None


def _check_checkpoint(raw: Any, where: str, errors: list[str]) -> dict[str, Any]:
    out = dict(CHECKPOINT_DEFAULTS)
    if raw is None:
        return out
    if not isinstance(raw, Mapping):
        errors.append(f"{where}: expected a mapping, got {raw!r}")
        return out
    for key, value in _coerce_tree(raw).items():
        path = f"{where}.{key}"
        if key not in CHECKPOINT_DEFAULTS:
            errors.append(_unknown(where, key, list(CHECKPOINT_DEFAULTS)))
        elif key == "checkpoint_frequency" and not (
            isinstance(value, int) and not isinstance(value, bool) and value >= 0
        ):
            errors.append(f"{path}: expected an integer >= 0 (0: never), got {value!r}")
        elif key == "checkpoint_at_end" and not isinstance(value, bool):
            errors.append(f"{path}: expected true or false, got {value!r}")
        elif (
            key == "num_to_keep"
            and value is not None
            and not (isinstance(value, int) and not isinstance(value, bool) and value >= 1)
        ):
            errors.append(f"{path}: expected an integer >= 1 or null (keep all), got {value!r}")
        elif key == "checkpoint_score_attribute" and value is not None:
            if not isinstance(value, str):
                errors.append(f"{path}: expected a result key, got {value!r}")
            else:
                _check_result_key(value, path, errors)
        elif key == "checkpoint_score_order" and value not in ("max", "min"):
            errors.append(f"{path}: expected 'max' or 'min', got {value!r}")
        out[key] = value
    return out


def _check_tune_config(raw: Any, where: str, errors: list[str]) -> dict[str, Any]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        errors.append(f"{where}: expected a mapping, got {raw!r}")
        return {}
    out: dict[str, Any] = {}
    for key, value in _coerce_tree(raw).items():
        path = f"{where}.{key}"
        if key == "num_samples":
            errors.append(f"{path}: num_samples is an experiment key (next to run:)")
        elif key not in TUNE_CONFIG_KEYS:
            errors.append(_unknown(where, key, TUNE_CONFIG_KEYS))
        elif key == "metric":
            if not isinstance(value, str):
                errors.append(f"{path}: expected a result key, got {value!r}")
            else:
                _check_result_key(value, path, errors)
        elif key == "mode" and value not in ("max", "min"):
            errors.append(f"{path}: expected 'max' or 'min', got {value!r}")
        elif key == "max_concurrent_trials" and not (
            isinstance(value, int) and not isinstance(value, bool) and value >= 1
        ):
            errors.append(f"{path}: expected an integer >= 1, got {value!r}")
        elif key == "time_budget_s" and not (_is_number(value) and value > 0):
            errors.append(f"{path}: expected seconds > 0, got {value!r}")
        elif key == "reuse_actors" and not isinstance(value, bool):
            errors.append(f"{path}: expected true or false, got {value!r}")
        elif key == "scheduler":
            value = _check_choice_spec(value, path, SCHEDULERS, "scheduler", errors)
        elif key == "search_alg":
            value = _check_choice_spec(value, path, SEARCH_ALGS, "search_alg", errors)
        out[key] = value
    if ("metric" in out) != ("mode" in out):
        errors.append(f"{where}: give both metric and mode, or neither")
    return out


_TIME_ATTR = _Option(
    lambda v: isinstance(v, str) and bool(v),
    "a result key that grows, e.g. training_iteration or time_total_s",
)


@dataclasses.dataclass(frozen=True)
class _Choice:
    """A scheduler or searcher a YAML can name: the class and the arguments it may pass."""

    cls: str  # `pkg.module.Name`, imported when the run starts
    options: dict[str, _Option]
    aliases: tuple[str, ...] = ()


#: `tune_config.scheduler.type` values (the names of `ray.tune.schedulers.create_scheduler`). The
#: metric and mode come from `tune_config` (default: the highest episode_return_mean).
SCHEDULERS: dict[str, _Choice] = {
    "asha": _Choice(
        "ray.tune.schedulers.ASHAScheduler",
        {
            "time_attr": _TIME_ATTR,
            "max_t": _number_above(0),
            "grace_period": _number_above(0),
            "reduction_factor": _number_above(1),
            "brackets": _int_at_least(1),
            "stop_last_trials": _FLAG,
        },
        aliases=("async_hyperband",),
    ),
    "hyperband": _Choice(
        "ray.tune.schedulers.HyperBandScheduler",
        {
            "time_attr": _TIME_ATTR,
            "max_t": _number_above(0),
            "reduction_factor": _number_above(1),
            "stop_last_trials": _FLAG,
        },
    ),
    "median_stopping_rule": _Choice(
        "ray.tune.schedulers.MedianStoppingRule",
        {
            "time_attr": _TIME_ATTR,
            "grace_period": _number_above(0, inclusive=True),
            "min_samples_required": _int_at_least(1),
            "min_time_slice": _number_above(0, inclusive=True),
            "hard_stop": _FLAG,
        },
    ),
    "fifo": _Choice("ray.tune.schedulers.FIFOScheduler", {}),
}


#: `tune_config.search_alg.type` values. Tune's random/grid search; model-based searchers
#: (optuna, hyperopt, ...) need packages this plugin does not depend on.
SEARCH_ALGS: dict[str, _Choice] = {
    "random": _Choice(
        "ray.tune.search.BasicVariantGenerator",
        {
            "random_state": _int_at_least(0),
            "constant_grid_search": _FLAG,
            "max_concurrent": _int_at_least(0),
        },
        aliases=("variant_generator", "basic_variant"),
    ),
}


def _choice_by_name(table: Mapping[str, _Choice]) -> dict[str, str]:
    names = {name: name for name in table}
    names.update({a: name for name, c in table.items() for a in c.aliases})
    return names


def _check_choice_spec(
    raw: Any, path: str, table: Mapping[str, _Choice], what: str, errors: list[str]
) -> Any:
    """Checks `{type: NAME, **arguments}` against `table`; returns it with the canonical type.

    A bare `NAME` string is accepted for `{type: NAME}`.
    """
    names = _choice_by_name(table)
    if isinstance(raw, str):
        raw = {"type": raw}
    if not isinstance(raw, Mapping) or "type" not in raw:
        errors.append(
            f"{path}: expected {{type: NAME, <arguments>}}, NAME one of {', '.join(names)}; "
            f"got {raw!r}"
        )
        return raw
    kind = raw["type"]
    if kind not in names:
        errors.append(_unknown(path, str(kind), list(names), f"{what} type"))
        return dict(raw)
    choice = table[names[kind]]
    for key, value in raw.items():
        if key == "type":
            continue
        if key in ("metric", "mode"):
            errors.append(f"{path}.{key}: set it once, as tune_config.{key}")
        elif key not in choice.options:
            errors.append(
                _unknown(path, str(key), list(choice.options), f"{what} {kind!r} argument")
                if choice.options
                else f"{path}.{key}: {what} {kind!r} takes no arguments"
            )
        elif not choice.options[key].ok(value):
            errors.append(f"{path}.{key}: expected {choice.options[key].expected}, got {value!r}")
        elif choice.options[key] is _TIME_ATTR:
            _check_result_key(value, f"{path}.{key}", errors)
    if (
        names[kind] == "asha"
        and _is_number(raw.get("grace_period"))
        and _is_number(raw.get("max_t"))
        and raw["grace_period"] > raw["max_t"]
    ):
        errors.append(f"{path}: grace_period {raw['grace_period']} exceeds max_t {raw['max_t']}")
    return {**raw, "type": names[kind]}


def _build_choice(spec: Mapping[str, Any], table: Mapping[str, _Choice]) -> Any:
    arguments = {k: v for k, v in spec.items() if k != "type"}
    return _import_object(table[spec["type"]].cls)(**arguments)
