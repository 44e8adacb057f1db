"""Tuned-example YAMLs, the format of the removed `rllib train file.yaml`: load, check, run.

```yaml
my-experiment:
  run: PPO                      # a Tune-registered trainable (RLlib's, or the plugin's)
  env: abmapper_per_agent       # a Tune-registered env, a gymnasium id, or "module:EnvId"
  stop: {training_iteration: 10, num_env_steps_sampled_lifetime: 100000}
  checkpoint_config: {checkpoint_frequency: 5, checkpoint_at_end: true, num_to_keep: 3}
  num_samples: 1
  tune_config:                  # tune.TuneConfig fields; scheduler/search_alg as {type: ...}
    metric: env_runners/episode_return_mean
    mode: max
    scheduler: {type: asha, max_t: 10, grace_period: 2}
  config:                       # AlgorithmConfig fields, the `to_dict()` / `from_dict()` form
    lr: {loguniform: [1e-5, 1e-3]}
    env_config: {scenario: tiny, flatten_observations: true}
    policies: [shared]
    policy_mapping_fn: {type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}
```

`load_experiments` checks everything before Ray starts and raises `ConfigError` naming the file,
the experiment and the key, with a did-you-mean: experiment keys, `config` keys against the
trainable's default config (RLlib's own `update_from_dict` sets any typo as a new attribute),
search-space arguments, the env name, and, for this package's envs, `env_config` (every candidate
of its search spaces). Two YAML gaps are closed on the way:

* PyYAML (YAML 1.1) reads `3e-4`, `1e5` and `1.0e5` as *strings*; such strings are converted to
  numbers everywhere inside `config` and `stop` (`1e5` becomes the int 100000).
* A YAML file cannot hold a Python callable. `policy_mapping_fn` takes RLlib's own YAML form,
  `{type: pkg.module.CallableClass, **kwargs}`, which `AlgorithmConfig.multi_agent()` builds with
  `from_config`; `MapAllAgentsTo` here maps every agent to one module.

`check_trials` then runs RLlib's own `AlgorithmConfig.validate()` on each representative trial
config and checks it fits the CPUs (still without Ray). `build_param_space` gives Tune a plain
dict of only the keys the YAML sets; each trial's `Algorithm.__init__` merges it over
`get_default_config()` (see its docstring for why). `run_experiment` runs (or `--resume`s) one
experiment with a per-iteration `ProgressPrinter`; `summarize` reports the best trial.
`make_tune_config` builds the scheduler and searcher named in `tune_config` (`SCHEDULERS`,
`SEARCH_ALGS`; unknown types, arguments and values are `ConfigError`s like the rest).
`rllib_abmapper.cli` (`abmapper train FILE.yaml`) strings these together.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
import math
import numbers
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import yaml
from ray import tune
from ray.tune import Callback
from ray.tune.stopper import Stopper

from rllib_abmapper import run_recovery
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.final_evaluation import FinalEvaluation, check_final_evaluation
from rllib_abmapper.registration import ENV_NAMES

__all__ = [
    "EXPERIMENT_KEYS",
    "SCHEDULERS",
    "SEARCH_ALGS",
    "SEARCH_SPACE_KEYS",
    "Experiment",
    "MapAllAgentsTo",
    "ProgressPrinter",
    "ResultStopper",
    "build_param_space",
    "check_trials",
    "load_experiments",
    "make_tune_config",
    "parse_experiments",
    "resolve_trainable",
    "run_experiment",
    "summarize",
    "to_search_space",
    "with_overrides",
]

#: Keys of one experiment.
EXPERIMENT_KEYS = (
    "run",
    "env",
    "stop",
    "config",
    "checkpoint_config",
    "num_samples",
    "tune_config",
    "final_evaluation",
)

#: Keys of the old `tune.run_experiments` format and where they went.
_LEGACY_EXPERIMENT_KEYS = {
    "checkpoint_freq": "checkpoint_config.checkpoint_frequency",
    "checkpoint_at_end": "checkpoint_config.checkpoint_at_end",
    "keep_checkpoints_num": "checkpoint_config.num_to_keep",
    "checkpoint_score_attr": "checkpoint_config.checkpoint_score_attribute",
    "metric": "tune_config.metric",
    "mode": "tune_config.mode",
    "max_concurrent_trials": "tune_config.max_concurrent_trials",
    "local_dir": "the --storage-path option",
    "storage_path": "the --storage-path option",
}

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

#: One-key dicts that are search spaces, and the `ray.tune` function each becomes.
SEARCH_SPACE_KEYS = (
    "grid_search",
    "choice",
    "uniform",
    "loguniform",
    "randint",
    "quniform",
    "randn",
)

#: `AlgorithmConfig.multi_agent()` arguments; `build_param_space` routes them through it.
MULTI_AGENT_KEYS = (
    "policies",
    "policy_mapping_fn",
    "policies_to_train",
    "count_steps_by",
    "policy_map_capacity",
    "policy_states_are_swappable",
    "observation_fn",
)

#: Names `AlgorithmConfig.update_from_dict` translates (its `_translate_special_keys`), mapped to
#: the `to_dict()` name we store them under.
_RLLIB_ALIASES = {
    "lambda_": "lambda",
    "input_": "input",
    "num_workers": "num_env_runners",
    "callbacks_class": "callbacks",
    "framework_str": "framework",
    "create_env_on_local_worker": "create_env_on_driver",
    "custom_evaluation_function": "custom_eval_function",
    "num_cpus_for_driver": "num_cpus_for_main_process",
}

#: Renamed or removed settings and what to write instead (hints only).
_RENAMED = {
    "num_rollout_workers": "num_env_runners",
    "num_envs_per_worker": "num_envs_per_env_runner",
    "num_cpus_per_worker": "num_cpus_per_env_runner",
    "num_gpus_per_worker": "num_gpus_per_env_runner",
    "custom_resources_per_worker": "custom_resources_per_env_runner",
    "evaluation_num_workers": "evaluation_num_env_runners",
    "num_learner_workers": "num_learners",
    "num_cpus_per_learner_worker": "num_cpus_per_learner",
    "num_gpus_per_learner_worker": "num_gpus_per_learner",
    "num_cpus_for_local_worker": "num_cpus_for_main_process",
    "ignore_worker_failures": "ignore_env_runner_failures",
    "recreate_failed_workers": "restart_failed_env_runners",
    "recreate_failed_env_runners": "restart_failed_env_runners",
    "max_num_worker_restarts": "max_num_env_runner_restarts",
    "delay_between_worker_restarts_s": "delay_between_env_runner_restarts_s",
    "num_consecutive_worker_failures_tolerance": "num_consecutive_env_runner_failures_tolerance",
    "validate_workers_after_construction": "validate_env_runners_after_construction",
    "worker_health_probe_timeout_s": "env_runner_health_probe_timeout_s",
    "worker_restore_timeout_s": "env_runner_restore_timeout_s",
    "sgd_minibatch_size": "minibatch_size",
    "num_sgd_iter": "num_epochs",
    "vf_share_layers": "model_config.vf_share_layers",
}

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

# PyYAML's float needs a dot AND a signed exponent; these are the numbers it leaves as strings.
_EXP_NUMBER = re.compile(r"[-+]?(\d[\d_]*(\.[\d_]*)?|\.[\d_]+)[eE][-+]?\d+")

_DEFAULT_METRIC = "env_runners/episode_return_mean"

#: `(result key, label, format)` of the progress lines and the final summary.
PROGRESS_METRICS = (
    ("num_env_steps_sampled_lifetime", "env steps", "{:,.0f}"),
    ("env_runners/episode_return_mean", "return", "{:.3f}"),
    ("env_runners/success_rate", "success", "{:.3f}"),
    ("env_runners/collision_rate", "collisions", "{:.4f}"),
)


@dataclasses.dataclass
class Experiment:
    """One experiment of a tuned YAML, checked and with numbers coerced.

    Attributes:
        name: the experiment's key in the file (Tune's run name and folder).
        run: the Tune-registered trainable, e.g. `PPO`.
        env: the env name put into the config, or None.
        stop: flat result-key thresholds (`env_runners/episode_return_mean: 200`).
        config: the AlgorithmConfig fields as written (canonical `to_dict()` names, search-space
            dicts not yet converted; see `build_param_space`).
        checkpoint_config: `tune.CheckpointConfig` arguments, defaults filled in.
        num_samples: Tune samples of the search space.
        tune_config: further `tune.TuneConfig` arguments (`metric`, `mode`, ...); `scheduler`
            and `search_alg` as checked `{type: NAME, **arguments}` dicts (`make_tune_config`
            builds them).
        source: the file it came from, for messages.
        final_evaluation: the held-out evaluation after training (`final_evaluation.py`), or None.
    """

    name: str
    run: str
    env: str | None = None
    stop: dict[str, float] = dataclasses.field(default_factory=dict)
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    checkpoint_config: dict[str, Any] = dataclasses.field(
        default_factory=lambda: dict(CHECKPOINT_DEFAULTS)
    )
    num_samples: int = 1
    tune_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = "<yaml>"
    final_evaluation: FinalEvaluation | None = None


class MapAllAgentsTo:
    """A `policy_mapping_fn` a YAML can name: every agent maps to one module.

    ```yaml
    policies: [shared]
    policy_mapping_fn: {type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}
    ```

    Args:
        module_id: the module (policy) id every agent uses.
    """

    def __init__(self, module_id: str = "shared"):
        self.module_id = module_id

    def __call__(self, agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
        """Returns `module_id` for any agent."""
        del agent_id, episode, kwargs
        return self.module_id

    def __repr__(self) -> str:
        return f"MapAllAgentsTo({self.module_id!r})"


# --------------------------------------------------------------------------- helpers


def _hint(name: str, allowed: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


#: Up to this many allowed names are listed in full; longer lists show the closest few.
_LIST_ALL_UP_TO = 30


def _unknown(where: str, key: str, allowed: Sequence[str], what: str = "key") -> str:
    if len(allowed) <= _LIST_ALL_UP_TO:
        return (
            f"{where}: unknown {what} {key!r}{_hint(key, allowed)} "
            f"Allowed: {', '.join(sorted(allowed))}"
        )
    # RLlib's config has about 250 keys: a line of all of them hides the few that matter.
    close = difflib.get_close_matches(key, list(allowed), n=5, cutoff=0.4)
    return (
        f"{where}: unknown {what} {key!r}{_hint(key, allowed)} "
        f"Closest of the {len(allowed)} allowed: {', '.join(close) if close else 'none'}"
    )


def _is_number(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)  # numpy scalars too


def _coerce_number(value: Any) -> Any:
    """`"3e-4"` -> 0.0003, `"1e5"` -> 100000; any other value unchanged."""
    if not isinstance(value, str) or not _EXP_NUMBER.fullmatch(value.strip()):
        return value
    text = value.strip().replace("_", "")
    number = float(text)
    mantissa, _, exponent = text.lower().partition("e")
    if "." not in mantissa and int(exponent) >= 0 and number.is_integer():
        return int(number)
    return number


def _coerce_tree(value: Any) -> Any:
    """`_coerce_number` on every string of a nested YAML value."""
    if isinstance(value, Mapping):
        return {k: _coerce_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_coerce_tree(v) for v in value]
    return _coerce_number(value)


def _is_search_space(value: Any) -> bool:
    return isinstance(value, Mapping) and len(value) == 1 and next(iter(value)) in SEARCH_SPACE_KEYS


def _contains_search_space(value: Any) -> bool:
    if _is_search_space(value):
        return True
    if isinstance(value, Mapping):
        return any(_contains_search_space(v) for v in value.values())
    if isinstance(value, list):
        return any(_contains_search_space(v) for v in value)
    return False


def _numbers(args: Any, n: int, kind: str, path: str, integers: bool = False) -> list[Any]:
    form = {
        "uniform": "[low, high]",
        "loguniform": "[low, high] with 0 < low",
        "randint": "[low, high] (integers, high excluded)",
        "quniform": "[low, high, q]",
        "randn": "[mean, sd]",
    }[kind]
    if not isinstance(args, list) or len(args) != n:
        raise ConfigError(f"{path}: {kind} takes {form}, got {args!r}")
    for a in args:
        ok = isinstance(a, int) and not isinstance(a, bool) if integers else _is_number(a)
        if not ok or (not integers and not math.isfinite(a)):
            need = "integers" if integers else "finite numbers"
            raise ConfigError(f"{path}: {kind} takes {form} of {need}, got {args!r}")
    return args


def to_search_space(spec: Mapping[str, Any], path: str = "config") -> Any:
    """Converts one search-space dict to its `ray.tune` object.

    Args:
        spec: a one-key dict: `{grid_search: [...]}`, `{choice: [...]}`, `{uniform: [lo, hi]}`,
            `{loguniform: [lo, hi]}`, `{randint: [lo, hi]}` (hi excluded),
            `{quniform: [lo, hi, q]}` or `{randn: [mean, sd]}`.
        path: where it sits, for messages (`config.model_config.fcnet_hiddens`).

    Returns:
        `tune.grid_search(...)`, `tune.choice(...)`, `tune.uniform(...)`, ...

    Raises:
        ConfigError: naming `path`, for a bad argument list or a nested search space inside a
            `grid_search`/`choice` candidate.
    """
    if not _is_search_space(spec):
        raise ConfigError(f"{path}: not a search space; expected one of {SEARCH_SPACE_KEYS}")
    kind, args = next(iter(spec.items()))
    args = _coerce_tree(args)
    if kind in ("grid_search", "choice"):
        if not isinstance(args, list) or not args:
            raise ConfigError(f"{path}: {kind} takes a non-empty list, got {args!r}")
        for i, candidate in enumerate(args):
            if _contains_search_space(candidate):
                raise ConfigError(
                    f"{path}.{kind}[{i}]: a search space inside a {kind} candidate is not "
                    "supported by Tune; list concrete values"
                )
        return tune.grid_search(args) if kind == "grid_search" else tune.choice(args)
    if kind == "randint":
        lo, hi = _numbers(args, 2, kind, path, integers=True)
        if lo >= hi:
            raise ConfigError(f"{path}: randint needs low < high (high is excluded), got {args}")
        return tune.randint(lo, hi)
    if kind == "randn":
        mean, sd = _numbers(args, 2, kind, path)
        if sd <= 0:
            raise ConfigError(f"{path}: randn needs sd > 0, got {args}")
        return tune.randn(mean, sd)
    if kind == "quniform":
        lo, hi, q = _numbers(args, 3, kind, path)
        if lo >= hi or q <= 0:
            raise ConfigError(f"{path}: quniform needs low < high and q > 0, got {args}")
        return tune.quniform(lo, hi, q)
    lo, hi = _numbers(args, 2, kind, path)
    if lo >= hi:
        raise ConfigError(f"{path}: {kind} needs low < high, got {args}")
    if kind == "loguniform":
        if lo <= 0:
            raise ConfigError(f"{path}: loguniform needs 0 < low < high, got {args}")
        return tune.loguniform(lo, hi)
    return tune.uniform(lo, hi)


def _convert(value: Any, path: str) -> Any:
    """Replaces every search-space dict inside `value` by its Tune object."""
    if _is_search_space(value):
        return to_search_space(value, path)
    if isinstance(value, Mapping):
        return {k: _convert(v, f"{path}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_convert(v, f"{path}[{i}]") for i, v in enumerate(value)]
    return value


def _representatives(spec: Mapping[str, Any]) -> list[Any]:
    """Values a (valid) search space can take that are worth checking: ends and an inner point.

    The inner point of a continuous range is not a round number, so an integer field given a
    `uniform` range fails the check like it would fail in a trial.
    """
    kind, args = next(iter(spec.items()))
    args = _coerce_tree(args)
    if kind in ("grid_search", "choice"):
        return list(args)
    if kind == "randint":
        return [args[0], args[1] - 1]
    if kind == "randn":
        return [args[0], args[0] + 0.37 * args[1]]
    lo, hi = args[0], args[1]
    inner = lo + 0.37 * (hi - lo)
    if kind == "loguniform":
        inner = math.exp(math.log(lo) + 0.37 * (math.log(hi) - math.log(lo)))
    if kind == "quniform":
        q = args[2]
        inner = round(inner / q) * q
    return [lo, hi, inner]


def _search_leaves(value: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    if _is_search_space(value):
        yield path, value
    elif isinstance(value, Mapping):
        for k, v in value.items():
            yield from _search_leaves(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _search_leaves(v, (*path, i))


def _replace(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, Mapping):
        return {k: (_replace(v, rest, new) if k == head else v) for k, v in value.items()}
    return [(_replace(v, rest, new) if i == head else v) for i, v in enumerate(value)]


def _concrete_variants(value: Any) -> Iterator[tuple[str, Any]]:
    """Concrete versions of `value` whose search spaces take representative values.

    Yields `(label, value)`: first every search space at its first candidate, then each
    candidate of each search space in turn, the others at their first.
    """
    leaves = list(_search_leaves(value))
    base = value
    for path, spec in leaves:
        base = _replace(base, path, _representatives(spec)[0])
    yield "", base
    for path, spec in leaves:
        kind = next(iter(spec))
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
        for candidate in _representatives(spec)[1:]:
            yield (
                f" (with {where.lstrip('.') or 'it'} = {candidate!r} from its {kind})",
                _replace(base, path, candidate),
            )


def _valid_search_space(value: Any) -> bool:
    try:
        to_search_space(value)
    except ConfigError:
        return False
    return True


def _candidates(value: Any) -> list[Any]:
    """The concrete values a config value can take (representatives of a search space).

    A malformed search space gives none: its error is reported on its own.
    """
    if _is_search_space(value):
        return _representatives(value) if _valid_search_space(value) else []
    return [value]


def _split_path(dotted: str) -> tuple[str, str]:
    """`pkg.module.Name` or `pkg.module:Name` as `(module, name)`."""
    module, sep, name = dotted.partition(":")
    if not sep:
        module, _, name = dotted.rpartition(".")
    return module, name


def _import_object(dotted: str) -> Any:
    """Imports `pkg.module.Name` or `pkg.module:Name`."""
    module, name = _split_path(dotted)
    if not module or not name:
        raise ImportError(f"{dotted!r} is not a 'pkg.module.Name' path")
    return getattr(importlib.import_module(module), name)


#: Packages a tuned YAML may name classes (and gymnasium env modules) from; others need
#: `abmapper train --allow-module MOD`. Importing a module runs its code, and a class spec is
#: instantiated with arguments from the file, so a YAML naming `subprocess.Popen` would run
#: a command: a data file must not run code its reader did not allow.
ALLOWED_MODULES = ("rllib_abmapper", "ray")

#: `config` keys (at any depth outside `env_config`) whose string value RLlib imports as a class
#: path (`update_from_dict`, `deserialize_type`); any `type:` of a mapping is one too.
_CLASS_PATH_KEYS = (
    "callbacks",
    "callbacks_class",
    "sample_collector",
    "custom_model",
    "policy_mapping_fn",  # `multi_agent()` builds a bare class path string with `from_config`
    "observation_fn",
)


def _module_allowed(module: str, allowed: Sequence[str]) -> bool:
    return any(module == m or module.startswith(f"{m}.") for m in allowed)


def _check_import_allowed(dotted: str, path: str, allowed: Sequence[str], errors: list[str]):
    """Whether the class path `dotted` (at `path`) may be imported; adds the error if not."""
    module, _ = _split_path(dotted)
    if _module_allowed(module, allowed):
        return True
    top = module.split(".")[0] or dotted
    errors.append(
        f"{path}: {dotted!r} is outside the modules a tuned YAML may import from "
        f"({', '.join(m + '.*' for m in allowed)}); if you trust it, rerun with "
        f"--allow-module {top}"
    )
    return False


def _class_paths(value: Any, path: str) -> Iterator[tuple[str, str]]:
    """`(path, dotted)` of every class path in a `config` value.

    Those are `type:` strings anywhere and the strings of `_CLASS_PATH_KEYS`; `env_config` is
    the env's data and is not searched.
    """
    if isinstance(value, Mapping):
        for key, sub in value.items():
            where = f"{path}.{key}"
            if key == "env_config":
                continue
            if isinstance(sub, str) and (key == "type" or key in _CLASS_PATH_KEYS):
                yield where, sub
            elif key in _CLASS_PATH_KEYS and isinstance(sub, list):
                yield from ((f"{where}[{i}]", s) for i, s in enumerate(sub) if isinstance(s, str))
            else:
                yield from _class_paths(sub, where)
    elif isinstance(value, list):
        for i, sub in enumerate(value):
            yield from _class_paths(sub, f"{path}[{i}]")


# --------------------------------------------------------------------------- trainable + schema


def _registered_trainables() -> list[str]:
    names: set[str] = set()
    try:
        from ray.rllib.algorithms.registry import ALGORITHMS

        names.update(ALGORITHMS)
    except ImportError:  # pragma: no cover - rllib is a dependency
        pass
    from ray.tune.registry import TRAINABLE_CLASS, _global_registry

    # Names registered in this process and not yet pushed to a cluster (a Tune internal).
    pending = getattr(_global_registry, "_to_flush", {})
    names.update(k for c, k in pending if c == TRAINABLE_CLASS)
    return sorted(n for n in names if not n.startswith("__"))


def resolve_trainable(run: str) -> Any:
    """The class (or function) Tune registered under `run`.

    Args:
        run: a Tune-registered trainable name (`PPO`, `APPO`, ..., or a plugin's).

    Returns:
        What `ray.tune.registry.get_trainable_cls(run)` returns.

    Raises:
        ConfigError: `run` is not registered; lists the names that are and how to register one.
    """
    from ray.tune.error import TuneError
    from ray.tune.registry import get_trainable_cls

    from rllib_abmapper.registration import ALGORITHM_NAMES, register

    if run in ALGORITHM_NAMES:
        # Tune's registry forgets names across ray.shutdown()/ray.init(); ours are re-added.
        register()
    try:
        with warnings.catch_warnings():
            # Registering RLlib's algorithms imports DreamerV3's debugging module, which makes a
            # gymnasium env at import time and prints four space warnings.
            warnings.filterwarnings("ignore", category=UserWarning, module="gymnasium")
            return get_trainable_cls(run)
    except ModuleNotFoundError as err:  # e.g. RLlib's DreamerV3 imports PIL on registration
        raise ConfigError(
            f"run: {run!r}: importing RLlib's algorithms failed ({err}); install the missing "
            "package (pillow for 'PIL')"
        ) from None
    except (TuneError, ValueError):
        names = _registered_trainables()
        raise ConfigError(
            f"run: unknown trainable {run!r}{_hint(run, names)} Registered: {', '.join(names)}. "
            "A custom algorithm must be registered with "
            "ray.tune.registry.register_trainable(name, AlgorithmClass) in a module imported "
            "before the run (`import rllib_abmapper` runs rllib_abmapper.register())"
        ) from None


@dataclasses.dataclass
class _Schema:
    """What `config` may hold for one trainable."""

    defaults: dict[str, Any]  # canonical (to_dict) name -> default value
    aliases: dict[str, str]  # other accepted name -> canonical name
    write_as: dict[str, str]  # canonical name -> name to put in the param space
    deprecated: set[str]
    default_config: Any  # the AlgorithmConfig (or dict); None for non-RLlib trainables
    builtin: bool  # an RLlib built-in algorithm (its default RLModule reads DefaultModelConfig)


_SCHEMAS: dict[str, _Schema | None] = {}


def _schema(run: str) -> _Schema | None:
    if run in _SCHEMAS:
        return _SCHEMAS[run]
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    try:
        from ray._common.deprecation import DEPRECATED_VALUE
    except ImportError:  # pragma: no cover - older layout
        DEPRECATED_VALUE = -1

    cls = resolve_trainable(run)
    if not (inspect.isclass(cls) and issubclass(cls, Algorithm)):
        _SCHEMAS[run] = None  # a plain Tune trainable: its config is free-form
        return None
    default = cls.get_default_config()
    raw = dict(default) if isinstance(default, dict) else default.to_dict()
    defaults: dict[str, Any] = {}
    aliases: dict[str, str] = {}
    write_as: dict[str, str] = {}
    deprecated: set[str] = set()
    config_cls = type(default) if isinstance(default, AlgorithmConfig) else None
    for key, value in raw.items():
        canonical = key
        prop = None
        if key.startswith("_") and config_cls is not None:
            prop = inspect.getattr_static(config_cls, key[1:], None)
        if isinstance(prop, property):
            canonical = key[1:]  # `_model_config` -> `model_config`
            aliases[key] = canonical
            # A read-only property must be written as its private attribute.
            write_as[canonical] = key if prop.fset is None else canonical
        if type(value) is int and value == DEPRECATED_VALUE:
            deprecated.add(canonical)
            continue
        defaults[canonical] = value
    aliases.update({a: c for a, c in _RLLIB_ALIASES.items() if c in defaults})
    schema = _Schema(
        defaults=defaults,
        aliases=aliases,
        write_as=write_as,
        deprecated=deprecated,
        default_config=default,
        builtin=cls.__module__.startswith("ray.rllib."),
    )
    _SCHEMAS[run] = schema
    return schema


# --------------------------------------------------------------------------- validation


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


def _flatten(value: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in value.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{key}/"))
        else:
            out[key] = v
    return out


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


# --------------------------------------------------------------------------- schedulers, searchers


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


def make_tune_config(exp: Experiment) -> Any:
    """The `tune.TuneConfig` of `exp`: its `tune_config` with the scheduler and searcher built.

    With a scheduler or searcher and no `tune_config.metric`, both use the metric the summary
    ranks by (the highest `env_runners/episode_return_mean`).

    Args:
        exp: a checked experiment.

    Returns:
        `tune.TuneConfig(num_samples=exp.num_samples, ...)`.
    """
    kwargs = dict(exp.tune_config)
    scheduler = kwargs.pop("scheduler", None)
    search_alg = kwargs.pop("search_alg", None)
    if scheduler is not None:
        kwargs["scheduler"] = _build_choice(scheduler, SCHEDULERS)
    if search_alg is not None:
        kwargs["search_alg"] = _build_choice(search_alg, SEARCH_ALGS)
    if (scheduler or search_alg) and "metric" not in kwargs:
        kwargs.update(metric=_DEFAULT_METRIC, mode="max")
    return tune.TuneConfig(num_samples=exp.num_samples, **kwargs)


def _check_search_spaces(value: Any, path: str, errors: list[str]) -> None:
    if _is_search_space(value):
        try:
            to_search_space(value, path)
        except ConfigError as err:
            errors.append(str(err))
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_search_spaces(v, f"{path}.{k}", errors)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_search_spaces(v, f"{path}[{i}]", errors)


def _canonical_keys(
    raw: Mapping[str, Any], schema: _Schema, where: str, errors: list[str]
) -> dict[str, Any]:
    """Checks the keys of a config dict against `schema`; returns it under canonical names."""
    allowed = list(schema.defaults)
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if not isinstance(key, str):
            errors.append(f"{where}: keys must be strings, got {key!r}")
            continue
        canonical = schema.aliases.get(key, key)
        if canonical in schema.deprecated or (canonical not in schema.defaults and key in _RENAMED):
            instead = _RENAMED.get(key)
            errors.append(
                f"{where}.{key}: deprecated in RLlib 2.60"
                + (f"; use {instead}" if instead else _hint(key, allowed))
            )
            continue
        if canonical not in schema.defaults:
            errors.append(_unknown(where, key, allowed, "config key"))
            continue
        if canonical in out:
            errors.append(f"{where}.{key}: given twice (also as {canonical!r} or an alias)")
            continue
        out[canonical] = value
    return out


def _check_value_types(config: Mapping[str, Any], schema: _Schema, where: str, errors: list[str]):
    """Light type checks against the defaults: numbers stay numbers, flags stay flags."""
    for key, value in config.items():
        default = schema.defaults.get(key)
        for candidate in _candidates(value):
            if _is_number(default) and isinstance(candidate, str):
                errors.append(f"{where}.{key}: expected a number, got {candidate!r}")
                break
            if (
                isinstance(default, bool)
                and candidate is not None
                and not isinstance(candidate, bool)
            ):
                errors.append(f"{where}.{key}: expected true or false, got {candidate!r}")
                break


def _check_class_spec(value: Any, path: str, errors: list[str], allowed: Sequence[str]) -> Any:
    """`{type: pkg.module.Class, **kwargs}` (or the bare path string) of a callable class."""
    if isinstance(value, str):
        value = {"type": value}
    if not isinstance(value, Mapping) or not isinstance(value.get("type"), str):
        errors.append(
            f"{path}: a YAML cannot hold a Python function; write "
            "{type: pkg.module.CallableClass, <constructor kwargs>}, e.g. "
            "{type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}"
        )
        return value
    if not _module_allowed(_split_path(value["type"])[0], allowed):
        return dict(value)  # refused by `_check_imports`, never imported
    try:
        obj = _import_object(value["type"])
    except (ImportError, AttributeError) as err:
        errors.append(f"{path}.type: cannot import {value['type']!r}: {err}")
        return dict(value)
    if not inspect.isclass(obj):
        errors.append(
            f"{path}.type: {value['type']!r} is not a class; RLlib calls it with the other keys "
            "as keyword arguments to build the mapping function, so name a callable class"
        )
    return dict(value)


def _check_multi_agent(
    config: dict[str, Any], schema: _Schema, where: str, errors: list[str], allowed: Sequence[str]
) -> None:
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    if "policies" in config:
        pol = config["policies"]
        if isinstance(pol, Mapping) and all(v is None for v in pol.values()):
            pol = config["policies"] = list(pol)
        if not (isinstance(pol, list) and pol and all(isinstance(p, str) for p in pol)):
            errors.append(f"{where}.policies: expected a non-empty list of module ids, got {pol!r}")
    if "policy_mapping_fn" in config:
        config["policy_mapping_fn"] = _check_class_spec(
            config["policy_mapping_fn"], f"{where}.policy_mapping_fn", errors, allowed
        )
    if "observation_fn" in config:
        errors.append(f"{where}.observation_fn: a Python callable; set it in a config class")
    if "count_steps_by" in config:
        errors.extend(
            f"{where}.count_steps_by: expected 'env_steps' or 'agent_steps', got {c!r}"
            for c in _candidates(config["count_steps_by"])
            if c not in ("env_steps", "agent_steps")
        )
    default = schema.default_config
    policies = config.get("policies")
    if policies is None and default is not None and not isinstance(default, dict):
        policies = list(default.policies)
    if not isinstance(policies, list):
        return
    if "policies_to_train" in config:
        ptt = config["policies_to_train"]
        if not (isinstance(ptt, list) and all(p in policies for p in ptt)):
            errors.append(
                f"{where}.policies_to_train: expected a list of ids from policies {policies}, "
                f"got {ptt!r}"
            )
    fn_spec = config.get("policy_mapping_fn")
    if (
        isinstance(fn_spec, Mapping)
        and str(fn_spec.get("type", "")).endswith("MapAllAgentsTo")
        and fn_spec.get("module_id", "shared") not in policies
    ):
        errors.append(
            f"{where}.policy_mapping_fn.module_id: {fn_spec.get('module_id', 'shared')!r} is not one of "
            f"policies {policies}"
        )
    default_fn = getattr(default, "policy_mapping_fn", None)
    if (
        fn_spec is None
        and "default_policy" not in policies
        and default_fn is AlgorithmConfig.DEFAULT_POLICY_MAPPING_FN
    ):
        errors.append(
            f"{where}: policies {policies} has no 'default_policy', but RLlib's default "
            "policy_mapping_fn maps every agent to 'default_policy'; add e.g. policy_mapping_fn: "
            f"{{type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: {policies[0]}}}"
        )


def _check_model_config(config: dict[str, Any], schema: _Schema, where: str, errors: list[str]):
    """Checks `model_config` keys where they are known.

    The default RLModule of RLlib's built-in algorithms reads only `DefaultModelConfig` fields, so
    any other key would be ignored silently.
    """
    value = config.get("model_config")
    if value is None:
        return
    for candidate in _candidates(value):
        if not isinstance(candidate, Mapping):
            errors.append(f"{where}.model_config: expected a mapping, got {candidate!r}")
            return
    if not schema.builtin:
        return
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    known = {f.name for f in dataclasses.fields(DefaultModelConfig)}
    default_mc = getattr(schema.default_config, "_model_config", None)
    if isinstance(default_mc, Mapping):
        known |= set(default_mc)
    errors.extend(
        _unknown(f"{where}.model_config", key, sorted(known), "model_config key")
        + " (the default RLModule of RLlib's algorithms reads only these)"
        for candidate in _candidates(value)
        for key in candidate
        if key not in known
    )


def _env_is_multi_agent(env: str) -> bool:
    return env in ENV_NAMES.values()


def _check_env(env: str, where: str, errors: list[str], allowed: Sequence[str]) -> None:
    if env in ENV_NAMES.values():
        return
    if ":" in env:  # gymnasium's "module:EnvId" imports the module
        _check_import_allowed(env, where, allowed, errors)
        return
    import gymnasium
    from ray.tune.registry import ENV_CREATOR, _global_registry

    if _global_registry.contains(ENV_CREATOR, env):
        return
    names = list(ENV_NAMES.values())
    names += [k for c, k in getattr(_global_registry, "_to_flush", {}) if c == ENV_CREATOR]

    if env in gymnasium.envs.registry:
        return
    names += list(gymnasium.envs.registry)
    close = difflib.get_close_matches(env, names, n=3, cutoff=0.6)
    errors.append(
        f"{where}: unknown env {env!r}"
        + (f"; did you mean {' or '.join(map(repr, close))}?" if close else "")
        + f" This package's envs: {', '.join(ENV_NAMES.values())}. Otherwise give a "
        "Tune-registered name (ray.tune.registry.register_env), a gymnasium id, or "
        "'pkg.module:EnvId' so gymnasium imports the module that registers it"
    )


def resolve_map_files(value: Any, base_dir: str) -> Any:
    """`value` (an `env_config`, search spaces and all) with every `map_file` made absolute.

    Relative paths are joined to `base_dir`: trials run in folders of their own, so they get
    the absolute path. `~` is expanded; other values are unchanged.
    """

    def resolve(path: Any) -> Any:
        if not isinstance(path, str) or not path:
            return path
        return os.path.normpath(os.path.join(base_dir, os.path.expanduser(path)))

    if isinstance(value, Mapping):
        out = {}
        for key, sub in value.items():
            if key == "map_file" and _is_search_space(sub):
                kind, args = next(iter(sub.items()))
                sub = {kind: [resolve(a) for a in args] if isinstance(args, list) else args}
            elif key == "map_file":
                sub = resolve(sub)
            else:
                sub = resolve_map_files(sub, base_dir)
            out[key] = sub
        return out
    if isinstance(value, list):
        return [resolve_map_files(v, base_dir) for v in value]
    return value


def _check_env_config(env_config: Any, where: str, errors: list[str]) -> None:
    """Builds one world per candidate env config (every grid-search and choice value).

    So a missing or malformed map, more agents than free cells or unreachable fixed tasks fail
    here, before Ray starts, and not in a trial.
    """
    from rllib_abmapper.env.grid_world import GridWorld

    if not all(_valid_search_space(spec) for _, spec in _search_leaves(env_config)):
        return  # the malformed search space is reported on its own
    seen: set[str] = set()
    for label, concrete in _concrete_variants(env_config if env_config is not None else {}):
        if not isinstance(concrete, Mapping):
            msg = f"{where}{label}: expected a mapping, got {concrete!r}"
        else:
            try:
                GridWorld(concrete)
                continue
            except ConfigError as err:
                msg = f"{where}{label}: {err}"
        if msg not in seen:
            seen.add(msg)
            errors.append(msg)


def _check_experiment(
    name: Any,
    spec: Any,
    source: str,
    allowed: Sequence[str] = ALLOWED_MODULES,
    base_dir: str = ".",
) -> tuple[Experiment | None, list[str]]:
    where = f"{source}: experiment {name!r}"
    errors: list[str] = []
    if not isinstance(name, str):
        return None, [f"{where}: experiment names must be strings"]
    if not isinstance(spec, Mapping):
        return None, [f"{where}: expected a mapping with run:, env:, config:, ..., got {spec!r}"]
    for key in spec:
        if key not in EXPERIMENT_KEYS:
            if key in _LEGACY_EXPERIMENT_KEYS:
                errors.append(
                    f"{where}: key {key!r} of the old format is not supported; use "
                    f"{_LEGACY_EXPERIMENT_KEYS[key]}"
                )
            else:
                errors.append(_unknown(where, str(key), EXPERIMENT_KEYS))
    run = spec.get("run")
    if not isinstance(run, str) or not run:
        errors.append(f"{where}: run: expected a trainable name such as PPO, got {run!r}")
        return None, errors
    try:
        schema = _schema(run)
    except ConfigError as err:
        errors.append(f"{where}: {err}")
        return None, errors

    stop = _check_stop(spec.get("stop"), f"{where}: stop", errors)
    checkpoint = _check_checkpoint(
        spec.get("checkpoint_config"), f"{where}: checkpoint_config", errors
    )
    tune_cfg = _check_tune_config(spec.get("tune_config"), f"{where}: tune_config", errors)
    num_samples = _coerce_number(spec.get("num_samples", 1))
    if not (
        isinstance(num_samples, int) and not isinstance(num_samples, bool) and num_samples >= 1
    ):
        errors.append(f"{where}: num_samples: expected an integer >= 1, got {num_samples!r}")
        num_samples = 1

    raw_config = spec.get("config") or {}
    if not isinstance(raw_config, Mapping):
        errors.append(f"{where}: config: expected a mapping, got {raw_config!r}")
        raw_config = {}
    raw_config = _coerce_tree(raw_config)
    cwhere = f"{where}: config"
    # Before anything below imports a class the file names (and RLlib instantiates it).
    for path, dotted in _class_paths(raw_config, cwhere):
        _check_import_allowed(dotted, path, allowed, errors)
    if schema is None:  # a plain Tune trainable: no RLlib schema to check against
        config = dict(raw_config)
    else:
        flat = dict(raw_config)
        legacy_ma = flat.pop("multiagent", None)
        if legacy_ma is not None:
            if not isinstance(legacy_ma, Mapping):
                errors.append(f"{cwhere}.multiagent: expected a mapping, got {legacy_ma!r}")
            else:
                for key, value in legacy_ma.items():
                    if key not in MULTI_AGENT_KEYS:
                        errors.append(_unknown(f"{cwhere}.multiagent", key, MULTI_AGENT_KEYS))
                    elif key in flat:
                        errors.append(f"{cwhere}.multiagent.{key}: also given as config.{key}")
                    else:
                        flat[key] = value
        config = _canonical_keys(flat, schema, cwhere, errors)
        _check_value_types(config, schema, cwhere, errors)
        _check_ranges(config, cwhere, errors)
        _check_multi_agent(config, schema, cwhere, errors, allowed)
        _check_model_config(config, schema, cwhere, errors)
        if "evaluation_config" in config and isinstance(config["evaluation_config"], Mapping):
            config["evaluation_config"] = _canonical_keys(
                config["evaluation_config"], schema, f"{cwhere}.evaluation_config", errors
            )
        if isinstance(config.get("callbacks"), str) and _module_allowed(
            _split_path(config["callbacks"])[0], allowed
        ):
            try:
                _import_object(config["callbacks"])
            except (ImportError, AttributeError) as err:
                errors.append(f"{cwhere}.callbacks: cannot import {config['callbacks']!r}: {err}")
    _check_search_spaces(config, cwhere, errors)

    env = spec.get("env")
    if "env" in config:
        if env is not None and config["env"] != env:
            errors.append(f"{where}: env {env!r} and config.env {config['env']!r} disagree")
        env = config.pop("env")
    if env is not None:
        if not isinstance(env, str):
            errors.append(f"{where}: env: expected an env name, got {env!r}")
            env = None
        else:
            _check_env(env, f"{where}: env", errors, allowed)
    if env is not None and _env_is_multi_agent(env):
        if "env_config" in config:
            config["env_config"] = resolve_map_files(config["env_config"], base_dir)
        _check_env_config(config.get("env_config"), f"{cwhere}.env_config", errors)
        if schema is not None and "policies" not in config:
            policies = getattr(schema.default_config, "policies", None) or {}
            if set(policies) == {"default_policy"}:
                errors.append(
                    f"{cwhere}: {env} is a MultiAgentEnv, but {run}'s config has the single "
                    "'default_policy', so RLlib would run it with the single-agent EnvRunner; "
                    "set policies: [shared] and policy_mapping_fn: "
                    "{type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}"
                )
    final_eval = None
    if "final_evaluation" in spec:
        search = num_samples > 1 or _contains_search_space(config)
        final_eval = check_final_evaluation(
            spec["final_evaluation"],
            env,
            config.get("env_config"),
            search,
            f"{where}: final_evaluation",
            errors,
        )
    exp = Experiment(
        name=name,
        run=run,
        env=env,
        stop=stop,
        config=config,
        checkpoint_config=checkpoint,
        num_samples=num_samples,
        tune_config=tune_cfg,
        source=source,
        final_evaluation=final_eval,
    )
    return exp, errors


def parse_experiments(
    data: Any,
    source: str = "<yaml>",
    allow_modules: Sequence[str] = (),
    base_dir: str | os.PathLike[str] | None = None,
) -> list[Experiment]:
    """Checks already-loaded YAML data (`{name: {run:, env:, ...}}`) and returns its experiments.

    Class paths (`type:` of `policy_mapping_fn` and the like, `callbacks`, a gymnasium
    `module:EnvId`) must come from `ALLOWED_MODULES` or `allow_modules`; any other is refused
    before it is imported.

    Args:
        data: what `yaml.safe_load` returned.
        source: the file name, for messages.
        allow_modules: further top-level modules the file may name classes from.
        base_dir: the folder a relative `env_config.map_file` is resolved against (default:
            the working directory); the experiments hold absolute paths.

    Returns:
        The experiments, in file order.

    Raises:
        ConfigError: one line per problem, each naming the file, experiment and key.
    """
    if not isinstance(data, Mapping) or not data:
        raise ConfigError(
            f"{source}: expected a mapping of experiment names to experiments "
            f"({{my-experiment: {{run: PPO, env: ..., config: {{...}}}}}}), got {data!r}"
        )
    experiments: list[Experiment] = []
    errors: list[str] = []
    allowed = (*ALLOWED_MODULES, *allow_modules)
    base = os.path.abspath(base_dir if base_dir is not None else os.getcwd())
    for name, spec in data.items():
        exp, errs = _check_experiment(name, spec, source, allowed, base)
        errors += errs
        if exp is not None:
            experiments.append(exp)
    if errors:
        raise ConfigError("\n".join(errors))
    return experiments


def load_experiments(
    path: str | os.PathLike[str], allow_modules: Sequence[str] = ()
) -> list[Experiment]:
    """Reads and checks a tuned YAML (with `yaml.safe_load` only).

    A relative `env_config.map_file` is resolved against the YAML's folder, and the
    experiment holds the absolute path (trials run in folders of their own).

    Args:
        path: the YAML file.
        allow_modules: further top-level modules its class paths may name (`--allow-module`).

    Returns:
        Its experiments, in file order.

    Raises:
        ConfigError: the file is missing or not YAML, or any experiment has an unknown key, an
            unknown trainable or env, a bad search space, or an invalid `env_config`; the message
            names the file, the experiment and the key, with a did-you-mean.
    """
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except OSError as err:
        raise ConfigError(f"{source}: cannot read: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {err}") from None
    return parse_experiments(data, source, allow_modules, os.path.dirname(os.path.abspath(source)))


def with_overrides(
    exp: Experiment,
    *,
    num_env_runners: int | None = None,
    stop_iters: int | None = None,
    stop_timesteps: int | None = None,
    num_samples: int | None = None,
) -> Experiment:
    """A copy of `exp` with command-line overrides applied.

    Args:
        exp: the experiment.
        num_env_runners: replaces `config.num_env_runners`.
        stop_iters: sets `stop.training_iteration`.
        stop_timesteps: sets `stop.num_env_steps_sampled_lifetime`.
        num_samples: replaces `num_samples`.

    Returns:
        The new experiment (`exp` is unchanged).
    """
    config = dict(exp.config)
    stop = dict(exp.stop)
    problems = []
    if num_env_runners is not None:
        config["num_env_runners"] = num_env_runners
        if not CONFIG_RANGES["num_env_runners"].ok(num_env_runners):
            problems.append(
                f"--num-env-runners: expected {CONFIG_RANGES['num_env_runners'].expected}, "
                f"got {num_env_runners!r}"
            )
    for flag, key, value in (
        ("--stop-iters", "training_iteration", stop_iters),
        ("--stop-timesteps", "num_env_steps_sampled_lifetime", stop_timesteps),
    ):
        if value is not None:
            stop[key] = value
            problem = _stop_problem(key, value)
            if problem:
                problems.append(f"{flag}: {problem}")
    if num_samples is not None and num_samples < 1:
        problems.append(f"--num-samples: expected an integer >= 1, got {num_samples}")
    if problems:
        raise ConfigError("\n".join(problems))
    if num_samples is not None:
        return dataclasses.replace(exp, config=config, stop=stop, num_samples=num_samples)
    return dataclasses.replace(exp, config=config, stop=stop)


# --------------------------------------------------------------------------- param space


def _merge_model_config(value: Any, default: Mapping[str, Any]) -> Any:
    if _is_search_space(value) and next(iter(value)) in ("grid_search", "choice"):
        kind, cands = next(iter(value.items()))
        return {kind: [{**default, **c} if isinstance(c, Mapping) else c for c in cands]}
    if isinstance(value, Mapping) and not _is_search_space(value):
        return {**default, **value}
    return value


def build_param_space(exp: Experiment) -> dict[str, Any]:
    """The `param_space` for `tune.Tuner(exp.run, param_space=...)`.

    A plain dict holding only what the YAML sets (plus `env`), search spaces as `ray.tune`
    objects. Each trial's `Algorithm.__init__` turns it into its config with
    `get_default_config().update_from_dict(trial_dict)` (and `default_resource_request` does the
    same), so every default the YAML does not touch comes from the algorithm's config class,
    Python objects included (`policies`, `policy_mapping_fn`, `rl_module_spec`, learner class):
    none of them pass through Tune or a `to_dict()` round trip. An `AlgorithmConfig` as
    `param_space` would be `to_dict()`-ed by Tune (258 keys per trial), and search-space objects
    cannot go through its setter methods (`multi_agent(count_steps_by=<Domain>)` raises).

    Names are translated where `update_from_dict` would not manage:

    * `model_config` (a read-only property) is written as `_model_config`, merged over the default
      config's model config (shallow), so the YAML overrides single keys of a plugin's defaults;
    * read-only properties in general are written as their private attribute;
    * the `multi_agent()` keys (`policies`, `policy_mapping_fn`, ...) go under `multiagent`,
      which `update_from_dict` passes to `multi_agent()`: that turns the id list into
      `PolicySpec`s and builds `{type: ...}` mapping classes (a bare `setattr` would do neither).

    Args:
        exp: a checked experiment.

    Returns:
        The dict.

    Raises:
        ConfigError: a search space is malformed (already caught by `load_experiments`).
    """
    schema = _schema(exp.run)
    space: dict[str, Any] = {}
    multi_agent: dict[str, Any] = {}
    for key, value in exp.config.items():
        path = f"config.{key}"
        if schema is None:
            space[key] = _convert(value, path)
            continue
        if key in MULTI_AGENT_KEYS:
            multi_agent[key] = _convert(value, path)
            continue
        if key == "model_config":
            default_mc = getattr(schema.default_config, "_model_config", None)
            if dataclasses.is_dataclass(default_mc) and not isinstance(default_mc, type):
                default_mc = dataclasses.asdict(default_mc)
            value = _merge_model_config(
                value, default_mc if isinstance(default_mc, Mapping) else {}
            )
        if key == "evaluation_config" and isinstance(value, Mapping):
            value = {schema.write_as.get(k, k): v for k, v in value.items()}
        space[schema.write_as.get(key, key)] = _convert(value, path)
    if multi_agent:
        space["multiagent"] = multi_agent
    if exp.env is not None:
        space["env"] = exp.env
    return space


def check_trials(exp: Experiment, num_cpus: float | None = None) -> dict[str, float]:
    """Runs RLlib's own config validation on the trials' configs, and checks they fit the CPUs.

    `Algorithm.default_resource_request` merges a trial dict over the default config and calls
    `AlgorithmConfig.validate()` (batch sizes, connector settings, ...), which Tune would
    otherwise do only after Ray started. It runs on every representative variant of the search
    spaces (`_concrete_variants`). A trial needing more CPUs than Ray has would stay PENDING for
    ever (`num_env_runners` defaults to 2 in PPO: 3 CPUs), so that is an error here too.

    Args:
        exp: a checked experiment, overrides applied.
        num_cpus: the CPUs of the Ray to be started; None skips the resource check.

    Returns:
        The largest resource request of one trial (`{"CPU": 3.0}`), empty for a non-RLlib
        trainable.

    Raises:
        ConfigError: RLlib rejects a trial's config, or a trial needs more than `num_cpus`.
    """
    if _schema(exp.run) is None:
        return {}
    cls = resolve_trainable(exp.run)
    where = f"{exp.source}: experiment {exp.name!r}"
    errors: list[str] = []
    most: dict[str, float] = {}
    for label, concrete in _concrete_variants(exp.config):
        trial = build_param_space(dataclasses.replace(exp, config=concrete))
        try:
            need = dict(cls.default_resource_request(trial).required_resources)
        except (ValueError, TypeError, KeyError, AttributeError, NotImplementedError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            errors.append(f"{where}: config{label}: RLlib rejects it: {first}")
            continue
        for key, value in need.items():
            most[key] = max(most.get(key, 0.0), value)
    cpus = most.get("CPU", 0.0)
    if num_cpus is not None and cpus > num_cpus:
        runners = exp.config.get("num_env_runners", "the default")
        errors.append(
            f"{where}: a trial needs {cpus:g} CPUs (1 for the algorithm and its local learner, 1 "
            f"per env runner; num_env_runners: {runners}) but Ray gets {num_cpus:g}, so it "
            "would wait for ever; lower num_env_runners (--num-env-runners) or raise --num-cpus"
        )
    if errors:
        raise ConfigError("\n".join(errors))
    return most


# --------------------------------------------------------------------------- running


def _flat_result(result: Mapping[str, Any]) -> dict[str, Any]:
    from ray.tune.utils import flatten_dict

    return flatten_dict(dict(result), delimiter="/")


#: The stop criteria of the runs this process drives, by experiment name (see `ResultStopper`).
_ACTIVE_STOP: dict[str, dict[str, float]] = {}


class ResultStopper(Stopper):
    """Stops a trial when any result key reaches its threshold (`result[key] >= value`).

    The rule of `RunConfig(stop={...})`, with criteria a resumed run can change. Tune keeps both
    forms across a restore: a stop dict sits in every trial's saved state, and a `Stopper` object
    is pickled into the experiment state, which `TuneController.__setstate__` puts back over the
    stopper of the new `RunConfig`. So the criteria this process runs with are looked up by
    experiment name in a module-level table the runner fills (`run_experiment`), and `criteria`
    is only the fallback (and is updated, so the saved state follows). Nested keys are
    `/`-joined. A key the first result lacks is reported once on stderr (it never stops a run).

    Args:
        criteria: `{result key: threshold}`.
        name: the experiment name whose current criteria apply, if the runner set them.
    """

    def __init__(self, criteria: Mapping[str, float], name: str | None = None):
        self.criteria = dict(criteria)
        self.name = name
        self._warned = False

    def current(self) -> dict[str, float]:
        """The criteria in force: the runner's for `name`, else the ones given."""
        if self.name is not None and self.name in _ACTIVE_STOP:
            self.criteria = dict(_ACTIVE_STOP[self.name])
        return self.criteria

    def met(self, result: Mapping[str, Any]) -> bool:
        """Whether `result` reaches any threshold."""
        flat = _flat_result(result)
        return any(k in flat and flat[k] >= v for k, v in self.current().items())

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        """Tune's per-result hook."""
        flat = _flat_result(result)
        criteria = self.current()
        if not self._warned:
            self._warned = True
            for key in criteria:
                if key not in flat:
                    close = difflib.get_close_matches(key, list(flat), n=3)
                    print(
                        f"abmapper: warning: stop criterion {key!r} is not in the results, so "
                        f"it never stops the run; similar keys: {close or 'none'}",
                        file=sys.stderr,
                    )
        return any(k in flat and flat[k] >= v for k, v in criteria.items())

    def stop_all(self) -> bool:
        """Never stops the whole experiment."""
        return False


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


def _resume_config(exp_path: str, stopper: ResultStopper) -> tuple[Any, int]:
    """How to resume the run at `exp_path`.

    Unfinished and errored trials always resume from their last checkpoint; finished ones too
    when their last result is short of the (new) stop criteria.

    Returns:
        The `ResumeConfig`, and how many finished trials it extends.
    """
    from ray.tune import ExperimentAnalysis, ResumeConfig

    analysis = ExperimentAnalysis(exp_path)
    extend = sum(
        1
        for trial in analysis.trials
        if trial.status == "TERMINATED" and not stopper.met(trial.last_result or {})
    )
    finished = ResumeConfig.ResumeType.RESUME if extend else ResumeConfig.ResumeType.SKIP
    return (
        ResumeConfig(
            unfinished=ResumeConfig.ResumeType.RESUME,
            errored=ResumeConfig.ResumeType.RESUME,
            finished=finished,
        ),
        extend,
    )


def run_experiment(
    exp: Experiment,
    storage_path: str,
    *,
    resume: bool = False,
    callbacks: Sequence[Callback] | None = None,
    log: Callable[[str], None] | None = None,
) -> Any:
    """Runs one experiment with Tune (Ray must be initialised, the plugin registered).

    Args:
        exp: a checked experiment (overrides applied).
        storage_path: the folder holding `<exp.name>/` (absolute).
        resume: continue `<storage_path>/<exp.name>` if it holds a run: unfinished and errored
            trials resume from their last checkpoint, and finished trials too when they are
            short of `exp.stop` (so `--stop-iters` can extend a finished run); otherwise start.
        callbacks: Tune callbacks of a new run (default: a `ProgressPrinter`); a resumed run
            keeps the ones saved with it.
        log: where to say what happens (default: stderr).

    Returns:
        Tune's `ResultGrid`.
    """
    say = log or (lambda text: print(f"abmapper: {text}", file=sys.stderr, flush=True))
    stopper = ResultStopper(exp.stop, exp.name)
    _ACTIVE_STOP[exp.name] = dict(exp.stop)
    cbs = list(callbacks) if callbacks is not None else [ProgressPrinter()]
    exp_path = os.path.join(storage_path, exp.name)
    # Tune saves its state and the trials' result files every TUNE_GLOBAL_CHECKPOINT_S
    # ("auto": 10 s or more); a killed driver loses what came after. Every 2 s here: the
    # files are small, and a resume then loses at most that.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    if resume and tune.Tuner.can_restore(exp_path):
        # As `_resume_config` decides: unfinished and errored trials, and finished ones short
        # of this run's stop criteria, run again.
        def will_resume(trial: Any) -> bool:
            return trial.status != "TERMINATED" or not stopper.met(trial.last_result or {})

        for note in run_recovery.repair_experiment_state(exp_path, will_resume):
            say(note)
        resume_config, extended = _resume_config(exp_path, stopper)
        # The run config (callbacks included) and the stopper come back from the saved state;
        # the stopper then applies `_ACTIVE_STOP[exp.name]`, this run's criteria.
        tuner = tune.Tuner.restore(
            exp_path,
            trainable=exp.run,
            resume_unfinished=True,
            resume_errored=True,
            _resume_config=resume_config,
        )
        say(
            f"resuming {exp_path} (trials keep the configs stored with the run; stop: "
            f"{exp.stop or 'none'}"
            + (f"; extending {extended} finished trial(s)" if extended else "")
            + ")"
        )
    else:
        if resume:
            say(f"nothing to resume at {exp_path}; starting a new run")
        tuner = tune.Tuner(
            exp.run,
            param_space=build_param_space(exp),
            tune_config=make_tune_config(exp),
            run_config=tune.RunConfig(
                name=exp.name,
                storage_path=storage_path,
                stop=stopper,
                callbacks=cbs,
                verbose=0,
                checkpoint_config=tune.CheckpointConfig(**exp.checkpoint_config),
            ),
        )
    started = time.perf_counter()
    try:
        results = tuner.fit()
    finally:
        _ACTIVE_STOP.pop(exp.name, None)
    say(f"{exp.name}: {len(results)} trial(s) in {time.perf_counter() - started:.1f} s")
    return results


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
