"""One experiment of a tuned YAML (`Experiment`): checked, parsed, loaded, overridden.

`with_overrides` applies the CLI's `--set KEY=VALUE` lines.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.final_evaluation import FinalEvaluation, check_final_evaluation
from rllib_abmapper.tuned_yaml.algorithm_config import (
    MULTI_AGENT_KEYS,
    _canonical_keys,
    _check_env,
    _check_env_config,
    _check_model_config,
    _check_multi_agent,
    _check_value_types,
    _env_is_multi_agent,
    _schema,
    resolve_map_files,
)
from rllib_abmapper.tuned_yaml.class_paths import (
    ALLOWED_MODULES,
    _check_import_allowed,
    _class_paths,
    _import_object,
    _module_allowed,
    _split_path,
)
from rllib_abmapper.tuned_yaml.ranges import CONFIG_RANGES, _check_ranges
from rllib_abmapper.tuned_yaml.search_spaces import _check_search_spaces, _contains_search_space
from rllib_abmapper.tuned_yaml.tune_options import (
    CHECKPOINT_DEFAULTS,
    _check_checkpoint,
    _check_stop,
    _check_tune_config,
    _stop_problem,
)
from rllib_abmapper.tuned_yaml.values import _coerce_number, _coerce_tree, _unknown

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
