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

The package, one concern a module (lower ones first; none imports a higher one):

* `values`: YAML number coercion, did-you-mean messages, flattening;
* `search_spaces`: `{grid_search: ...}`-style specs as Tune search spaces, their candidates;
* `class_paths`: importing `pkg.module.Name` paths, and the allow-list of packages a YAML may name;
* `result_keys`: RLlib 2.60 result keys (`stop:` / `metric:`), their legacy names;
* `ranges`: value checks (`CONFIG_RANGES`) for `config:` and scheduler / searcher arguments;
* `tune_options`: `stop:`, `checkpoint_config:`, `tune_config:`, `SCHEDULERS`, `SEARCH_ALGS`;
* `algorithm_config`: `config:` checked against the trainable's default config; `MapAllAgentsTo`;
* `experiment`: `Experiment`, parsing and loading the files, `with_overrides`;
* `param_space`: the param space Tune gets, and `check_trials` (RLlib's `validate()`, CPUs);
* `progress`: the per-iteration line (`format_metrics`, `ProgressPrinter`);
* `run`: `ResultStopper`, `make_tune_config`, `run_experiment` (and `--resume`);
* `report`: the end-of-run summary (`summarize`, `unfinished_trials`).
"""

from __future__ import annotations

# `os` stays a name of this module: tests name `rllib_abmapper.tuned_yaml.os` as a YAML `type:`
# path that imports but is not a class.
import os  # noqa: F401

from rllib_abmapper.tuned_yaml.algorithm_config import (
    MULTI_AGENT_KEYS,
    MapAllAgentsTo,
    resolve_map_files,
    resolve_trainable,
)
from rllib_abmapper.tuned_yaml.class_paths import ALLOWED_MODULES
from rllib_abmapper.tuned_yaml.experiment import (
    EXPERIMENT_KEYS,
    Experiment,
    load_experiments,
    parse_experiments,
    with_overrides,
)
from rllib_abmapper.tuned_yaml.param_space import build_param_space, check_trials
from rllib_abmapper.tuned_yaml.progress import ProgressPrinter, format_metrics
from rllib_abmapper.tuned_yaml.ranges import CONFIG_RANGES
from rllib_abmapper.tuned_yaml.report import summarize, unfinished_trials
from rllib_abmapper.tuned_yaml.result_keys import PROGRESS_METRICS
from rllib_abmapper.tuned_yaml.run import (
    _ACTIVE_STOP,  # noqa: F401  (tests register stop criteria in it)
    ResultStopper,
    make_tune_config,
    run_experiment,
)
from rllib_abmapper.tuned_yaml.search_spaces import SEARCH_SPACE_KEYS, to_search_space
from rllib_abmapper.tuned_yaml.tune_options import (
    CHECKPOINT_DEFAULTS,
    SCHEDULERS,
    SEARCH_ALGS,
    TUNE_CONFIG_KEYS,
)

__all__ = [
    "ALLOWED_MODULES",
    "CHECKPOINT_DEFAULTS",
    "CONFIG_RANGES",
    "EXPERIMENT_KEYS",
    "MULTI_AGENT_KEYS",
    "PROGRESS_METRICS",
    "SCHEDULERS",
    "SEARCH_ALGS",
    "SEARCH_SPACE_KEYS",
    "TUNE_CONFIG_KEYS",
    "Experiment",
    "MapAllAgentsTo",
    "ProgressPrinter",
    "ResultStopper",
    "build_param_space",
    "check_trials",
    "format_metrics",
    "load_experiments",
    "make_tune_config",
    "parse_experiments",
    "resolve_map_files",
    "resolve_trainable",
    "run_experiment",
    "summarize",
    "to_search_space",
    "unfinished_trials",
    "with_overrides",
]
