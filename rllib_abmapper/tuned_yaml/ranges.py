"""Value checks: the allowed ranges of `config:` keys (`CONFIG_RANGES`).

The same `_Option` checks describe the arguments of schedulers and searchers (`tune_options`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

from rllib_abmapper.tuned_yaml.search_spaces import _candidates
from rllib_abmapper.tuned_yaml.values import _is_number


@dataclasses.dataclass(frozen=True)
class _Option:
    """One argument of a scheduler or searcher: its check and how the message describes it."""

    ok: Callable[[Any], bool]
    expected: str


def _int_at_least(low: int) -> _Option:
    return _Option(
        lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low,
        f"an integer >= {low}",
    )


def _number_above(low: float, inclusive: bool = False) -> _Option:
    return _Option(
        lambda v: _is_number(v) and math.isfinite(v) and (v >= low if inclusive else v > low),
        f"a number {'>=' if inclusive else '>'} {low:g}",
    )


_FLAG = _Option(lambda v: isinstance(v, bool), "true or false")


def _number_in(low: float, high: float) -> _Option:
    return _Option(lambda v: _is_number(v) and low <= v <= high, f"a number in [{low:g}, {high:g}]")


def _or(option: _Option, *values: Any) -> _Option:
    return _Option(
        lambda v: any(v is x or v == x for x in values) or option.ok(v),
        f"{option.expected} or {' or '.join(map(repr, values))}".replace("None", "null"),
    )


def _number_or_schedule(option: _Option) -> _Option:
    # A learning rate may be a schedule, `[[timestep, value], ...]` (RLlib checks those).
    return _Option(lambda v: isinstance(v, list) or option.ok(v), option.expected)


#: Ranges of the RLlib `config` keys where a wrong value would not fail before a trial (or
#: would not fail at all: `gamma: 1.5` trains, on returns that grow without bound). Checked on
#: every candidate of a search space, and on the command-line overrides (`with_overrides`).
CONFIG_RANGES: dict[str, _Option] = {
    "gamma": _number_in(0, 1),
    "lambda": _number_in(0, 1),
    "lr": _number_or_schedule(_number_above(0)),
    "num_env_runners": _int_at_least(0),
    "num_envs_per_env_runner": _int_at_least(1),
    "num_learners": _int_at_least(0),
    "num_cpus_per_env_runner": _number_above(0),
    "num_gpus_per_learner": _number_above(0, inclusive=True),
    "train_batch_size": _int_at_least(1),
    "train_batch_size_per_learner": _or(_int_at_least(1), None),
    "minibatch_size": _or(_int_at_least(1), None),
    "num_epochs": _int_at_least(1),
    "rollout_fragment_length": _or(_int_at_least(1), "auto"),
    "clip_param": _number_above(0),
    "vf_clip_param": _number_above(0),
    "entropy_coeff": _number_or_schedule(_number_above(0, inclusive=True)),
    "vf_loss_coeff": _number_above(0, inclusive=True),
    "kl_coeff": _number_above(0, inclusive=True),
    "kl_target": _number_above(0),
    "grad_clip": _or(_number_above(0), None),
    "seed": _or(_int_at_least(0), None),
    "evaluation_interval": _or(_int_at_least(1), None, 0),
    "evaluation_duration": _or(_int_at_least(1), "auto"),
    "max_num_env_runner_restarts": _int_at_least(0),
}


def _check_ranges(config: Mapping[str, Any], where: str, errors: list[str]) -> None:
    """`CONFIG_RANGES` on every candidate value of `config` (canonical key names)."""
    for key, value in config.items():
        option = CONFIG_RANGES.get(key)
        if option is None:
            continue
        for candidate in _candidates(value):
            if not option.ok(candidate):
                errors.append(f"{where}.{key}: expected {option.expected}, got {candidate!r}")
                break
