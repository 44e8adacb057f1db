"""`config:` checked against the trainable's default config, and `MapAllAgentsTo`.

Keys, RLlib's aliases and renames, value types, `multi_agent`, `model_config`, `env` and
`env_config` are checked before Ray starts.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import os
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.names import ENV_NAMES
from rllib_abmapper.tuned_yaml.class_paths import _check_class_spec, _check_import_allowed
from rllib_abmapper.tuned_yaml.search_spaces import (
    _candidates,
    _concrete_variants,
    _is_search_space,
    _search_leaves,
    _valid_search_space,
)
from rllib_abmapper.tuned_yaml.values import _hint, _is_number, _unknown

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

    from rllib_abmapper.names import ALGORITHM_NAMES
    from rllib_abmapper.registration import register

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
            elif key == "map_file" and isinstance(sub, list):  # an episode_sampling list
                sub = [resolve(a) for a in sub]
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
    """Builds one world per candidate env config and per map its `episode_sampling` can draw.

    Candidates: every grid-search and choice value. So a missing or malformed map, more agents than free cells or unreachable fixed tasks fail
    here, before Ray starts, and not in a trial.
    """
    from rllib_abmapper.env.episode_sampling import check_episode_sampling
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
                # Every map an episode can draw, with the largest team, before Ray starts.
                check_episode_sampling(concrete)
                continue
            except ConfigError as err:
                msg = f"{where}{label}: {err}"
        if msg not in seen:
            seen.add(msg)
            errors.append(msg)
