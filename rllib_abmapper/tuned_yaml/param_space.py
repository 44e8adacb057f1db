"""The param space Tune gets (`build_param_space`) and the trial check (`check_trials`).

`check_trials` runs RLlib's `validate()` on each representative trial and checks the CPUs,
still without Ray.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml.algorithm_config import MULTI_AGENT_KEYS, _schema, resolve_trainable
from rllib_abmapper.tuned_yaml.experiment import Experiment
from rllib_abmapper.tuned_yaml.search_spaces import _concrete_variants, _convert, _is_search_space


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
