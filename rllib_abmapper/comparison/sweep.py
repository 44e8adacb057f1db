"""The comparison sweep: which runs (method x environment x seed), and training each one.

`plan_sweep` checks everything before Ray starts; `run_sweep` trains the runs that have no
result file yet as trials of one Tune experiment; each trial (`train_and_evaluate`) trains,
saves a checkpoint and `train.json`, then plays the held-out episodes (`held_out`) and writes
`result.json`. A trial whose `train.json` and checkpoint exist only evaluates, so a rerun with
other held-out settings does not train again.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rllib_abmapper.comparison.held_out import (
    HeldOut,
    check_world,
    evaluation_world,
    play,
    write_json_atomic,
)
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.episode_sampling import SAMPLING_KEY

#: `--methods` name -> (Tune trainable, tuned_examples folder, column label), in the paper's order.
METHODS: dict[str, tuple[str, str, str]] = {
    "mapper": ("Mapper", "mapper", "Mapper"),
    "mapper_attention": ("MapperAttention", "mapper_attention", "Mapper + attention"),
    "mapper_bicnet": ("MapperBicNet", "mapper_bicnet", "Mapper + BicNet"),
    "abmapper": ("ABMapper", "abmapper", "AB-Mapper"),
}


#: `--envs` name -> (tuned YAML file name, row label).
ENVS: dict[str, tuple[str, str]] = {
    "crowded_1": ("crowded_1.yaml", "crowded I"),
    "crowded_2": ("crowded_2.yaml", "crowded II"),
    "crowded_3": ("crowded_3.yaml", "crowded III"),
    "non_crowded": ("non_crowded.yaml", "non-crowded"),
    "tiny": ("debug_tiny.yaml", "tiny (not in the paper)"),
}


#: `(method, env)` -> the file used instead of `ENVS`'s: `abmapper/crowded_1.yaml` is the quick
#: start (yielding, re-planned routes, imitation of LRA*), not the paper's rules.
ENV_FILE_OVERRIDES: dict[tuple[str, str], str] = {
    ("abmapper", "crowded_1"): "crowded_1_paper_rules.yaml"
}


PAPER_ENVS = ("crowded_1", "crowded_2", "crowded_3", "non_crowded")


#: `--budget-unit` -> the result key the budget stops on.
BUDGET_KEYS = {
    "env_steps": "num_env_steps_sampled_lifetime",
    "episodes": "env_runners/num_episodes_lifetime",
}


#: `--learners`: `tuned` keeps the tuned YAML's `loss`; the others set it (the two columns of
#: the paper's table: each method's paper learner, and AB-Mapper's PPO on per-agent advantages).
LEARNERS = ("tuned", "actor_critic", "ppo")


RESULT_FILE = "result.json"
TRAIN_FILE = "train.json"


def default_tuned_dir() -> Path:
    """The tuned YAMLs shipped with the package (`tuned_examples/` in a checkout links here)."""
    return Path(__file__).resolve().parents[1] / "tuned_examples"


def _names(values: Sequence[str] | None, allowed: Sequence[str], flag: str) -> list[str]:
    """Splits `a,b c` forms, keeps order, drops repeats; ConfigError lists the allowed names."""
    out: list[str] = []
    for value in values or []:
        for name in str(value).split(","):
            name = name.strip()
            if not name:
                continue
            if name not in allowed:
                raise ConfigError(f"{flag}: unknown name {name!r}; allowed: {', '.join(allowed)}")
            if name not in out:
                out.append(name)
    if not out:
        raise ConfigError(f"{flag}: give at least one of {', '.join(allowed)}")
    return out


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run of the sweep (everything a Tune trial needs, all plain data).

    Attributes:
        method: a `METHODS` key.
        env: an `ENVS` key.
        seed: the algorithm's seed (`config.seed`).
        trainable: the Tune trainable name.
        param_space: the trial dict (`tuned_yaml.build_param_space`), seed and env included.
        env_config: the env config of training, reused for evaluation.
        yaml_path: the tuned YAML it came from.
        learner: a `LEARNERS` name.
    """

    method: str
    env: str
    seed: int
    trainable: str
    param_space: dict[str, Any]
    env_config: dict[str, Any]
    yaml_path: str
    learner: str = "tuned"

    @property
    def run_id(self) -> str:
        """`method__env__seedS` (`method-LEARNER__...` for a set learner), its folder name."""
        method = self.method if self.learner == "tuned" else f"{self.method}-{self.learner}"
        return f"{method}__{self.env}__seed{self.seed}"


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A checked sweep: the runs and the settings every run shares."""

    runs: list[RunSpec]
    budget: int
    budget_unit: str
    held_out: HeldOut
    out: Path

    def result_path(self, run: RunSpec) -> Path:
        """Where the run's `result.json` goes."""
        return self.out / "runs" / run.run_id / RESULT_FILE

    def env_worlds(self) -> dict[str, dict[str, Any]]:
        """Each env's training world (the classical rows play its held-out episodes)."""
        worlds: dict[str, dict[str, Any]] = {}
        for run in self.runs:
            worlds.setdefault(run.env, run.env_config)
        return worlds


def plan_sweep(
    methods: Sequence[str] | None,
    envs: Sequence[str] | None,
    seeds: Sequence[int | str] | None,
    budget: int,
    out: str | os.PathLike[str],
    *,
    budget_unit: str = "env_steps",
    held_out: HeldOut | None = None,
    learners: Sequence[str] | None = None,
    tuned_dir: str | os.PathLike[str] | None = None,
    num_cpus: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Sweep:
    """Checks every name and value and every run's config, before any Ray worker starts.

    `overrides` maps dotted config paths to values set in every run's tuned config, e.g.
    `{"model_config.mask_blocked_moves": "none"}`; they are checked like the YAML's own keys.
    `learners` (default `tuned`) multiplies the runs: one per `LEARNERS` name given.

    Raises:
        ConfigError: a bad name (the allowed ones listed), budget, seed, held-out setting or
            tuned YAML, a world where the runs of one env would not play the same held-out
            episodes, or a run that RLlib rejects or that needs more than `num_cpus`.
    """
    from rllib_abmapper import tuned_yaml

    method_names = _names(methods or list(METHODS), list(METHODS), "--methods")
    env_names = _names(envs or list(PAPER_ENVS), list(ENVS), "--envs")
    seed_list: list[int] = []
    for s in seeds if seeds is not None else [0, 1, 2]:
        for part in str(s).split(","):
            if not part.strip():
                continue
            try:
                seed_list.append(int(part))
            except ValueError:
                raise ConfigError(f"--seeds: {part!r} is not an integer") from None
    if not seed_list:
        raise ConfigError("--seeds: give at least one integer seed")
    if budget_unit not in BUDGET_KEYS:
        raise ConfigError(f"--budget-unit: {budget_unit!r}; allowed: {', '.join(BUDGET_KEYS)}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget <= 0:
        raise ConfigError(f"--budget: must be a positive integer ({budget_unit}), got {budget!r}")
    held_out = held_out or HeldOut()
    held_out.check()
    learner_names = _names(learners or ["tuned"], list(LEARNERS), "--learners")
    if learner_names != ["tuned"] and overrides and "loss" in overrides:
        raise ConfigError(
            "--config loss: --learners sets the loss of every run; give one of the two"
        )
    root = Path(tuned_dir) if tuned_dir is not None else default_tuned_dir()
    runs: list[RunSpec] = []
    for method in method_names:
        trainable, folder, _ = METHODS[method]
        for env in env_names:
            path = root / folder / ENV_FILE_OVERRIDES.get((method, env), ENVS[env][0])
            if not path.is_file():
                raise ConfigError(
                    f"--tuned-dir: {path} does not exist (method {method}, env {env})"
                )
            exps = tuned_yaml.load_experiments(path)
            exp = dataclasses.replace(
                exps[0], config=with_dotted_overrides(exps[0].config, overrides)
            )
            if exp.run != trainable:
                raise ConfigError(f"{path}: run: {exp.run!r}, expected {trainable!r} for {method}")
            if (exp.config.get("env_config") or {}).get(SAMPLING_KEY) is not None:
                # Each trial is evaluated on one fixed setting, the draws would be ignored.
                raise ConfigError(
                    f"--config env_config.{SAMPLING_KEY}: compare evaluates every trial on one "
                    "fixed setting and would ignore the settings drawn per episode; compare one "
                    f"team size and map family at a time, e.g. --config env_config.{SAMPLING_KEY}"
                    "=null --config env_config.num_agents=35 (values the spec draws from)"
                )
            if (exp.config.get("env_config") or {}).get("tasks") == "lifelong":
                # The table ranks one-shot success rates, which lifelong episodes do not have.
                raise ConfigError(
                    "--config env_config.tasks: compare ranks one-shot success rates; allowed: "
                    "one_shot (evaluate lifelong checkpoints with abmapper evaluate)"
                )
            env_config = dict(exp.config.get("env_config") or {})
            check_world(env_config, held_out, f"{method} on {env} ({path.name})")
            for learner, seed in itertools.product(learner_names, seed_list):
                loss = {} if learner == "tuned" else {"loss": learner}
                trial = dataclasses.replace(
                    exp,
                    config={**exp.config, **loss, "seed": seed},
                    stop={BUDGET_KEYS[budget_unit]: budget},
                )
                tuned_yaml.check_trials(trial, num_cpus=num_cpus)
                space = tuned_yaml.build_param_space(trial)
                runs.append(
                    RunSpec(
                        method=method,
                        env=env,
                        seed=seed,
                        trainable=trainable,
                        param_space=space,
                        env_config=env_config,
                        yaml_path=str(path),
                        learner=learner,
                    )
                )
    _check_same_worlds(runs, held_out)
    return Sweep(runs, budget, budget_unit, held_out, Path(out).expanduser().resolve())


def _check_same_worlds(runs: Sequence[RunSpec], held_out: HeldOut) -> None:
    """ConfigError when two runs of one env would play different held-out episodes."""
    first: dict[str, RunSpec] = {}
    for run in runs:
        ref = first.setdefault(run.env, run)
        a = evaluation_world(ref.env_config, held_out.map_seeds[0])
        b = evaluation_world(run.env_config, held_out.map_seeds[0])
        if a != b:
            keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            raise ConfigError(
                f"{run.yaml_path}: env_config differs from {ref.yaml_path} in {keys}, so "
                f"{run.method} and {ref.method} would not play the same {run.env} episodes; "
                "give every method's YAML of an env the same world (rewards may differ)"
            )


def with_dotted_overrides(config: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict:
    """A copy of `config` with each dotted `path: value` of `overrides` set (dicts created)."""
    out = copy.deepcopy(dict(config))
    for path, value in (overrides or {}).items():
        keys = path.split(".")
        if not all(keys):
            raise ConfigError(
                f"--config {path!r}: expected a dotted key such as model_config.hidden"
            )
        node = out
        for i, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                where = ".".join(keys[: i + 1])
                raise ConfigError(f"--config {path!r}: {where} is {child!r}, not a mapping")
            node = child
        node[keys[-1]] = value
    return out


def load_result(path: Path) -> dict[str, Any] | None:
    """A run's result file, or None when it is missing or unreadable (the run is redone)."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def finished_runs(sweep: Sweep) -> dict[str, dict[str, Any]]:
    """The results of runs already done (trained and played on these held-out episodes).

    A result played on other held-out episodes or action modes is not done: its trial plays
    them again from the saved checkpoint (`train.json`) without training.

    Raises:
        ConfigError: a result or `train.json` in `out` was made with another budget (mixing
            them would compare methods on unequal budgets).
    """
    done = {}
    for run in sweep.runs:
        found = {
            name: load_result(sweep.result_path(run).with_name(name))
            for name in (RESULT_FILE, TRAIN_FILE)
        }
        for data in found.values():
            budget = (data or {}).get("budget"), (data or {}).get("budget_unit")
            if data is not None and budget != (sweep.budget, sweep.budget_unit):
                raise ConfigError(
                    f"--out {sweep.out}: run {run.run_id} was trained with budget "
                    f"{budget[0]} {budget[1]}, this sweep asks for {sweep.budget} "
                    f"{sweep.budget_unit}; use another --out or the same budget"
                )
        result = found[RESULT_FILE]
        if result is not None and _played(result, sweep.held_out):
            done[run.run_id] = result
    return done


def _played(result: Mapping[str, Any], held_out: HeldOut) -> bool:
    """Whether `result` holds every action mode of `held_out` on its episodes."""
    if result.get("held_out") != held_out.as_dict():
        return False
    return all(a in (result.get("eval") or {}) for a in held_out.actions)


def _get(result: dict[str, Any], path: str, default: Any = math.nan) -> Any:
    value: Any = result
    for part in path.split("/"):
        if not isinstance(value, dict) or part not in value:
            return default
        value = value[part]
    return value


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _train(spec: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """Trains one run to its budget and saves it; returns what `train.json` holds."""
    from ray import tune
    from ray.tune.registry import get_trainable_cls

    cls = get_trainable_cls(spec["trainable"])
    config = cls.get_default_config().update_from_dict(spec["param_space"])
    algo = config.build_algo()
    curve: list[dict[str, float]] = []
    train_s = 0.0
    team_size = math.nan
    try:
        while True:
            result = algo.train()
            train_s += _float(result.get("time_this_iter_s"))
            env_steps = _float(_get(result, BUDGET_KEYS["env_steps"]))
            if math.isnan(env_steps):
                env_steps = _float(_get(result, "env_runners/num_env_steps_sampled_lifetime"))
            team_size = _float(_get(result, "env_runners/team_size", team_size))
            point = {
                "iteration": int(result["training_iteration"]),
                "env_steps": env_steps,
                "episodes": _float(_get(result, BUDGET_KEYS["episodes"])),
                "success_rate": _float(_get(result, "env_runners/success_rate")),
                "train_s": train_s,
            }
            curve.append(point)
            tune.report({k: v for k, v in point.items() if math.isfinite(v)})
            done_key = "env_steps" if spec["budget_unit"] == "env_steps" else "episodes"
            if point[done_key] >= spec["budget"]:
                break
        checkpoint = algo.save_to_path(str(run_dir / "checkpoint"))
    finally:
        algo.stop()
    last = curve[-1]
    agent_steps = last["env_steps"] * team_size
    return {
        "run_id": spec["run_id"],
        "method": spec["method"],
        "learner": spec["learner"],
        # The loss trained with: `actor_critic` (each method's paper loss) or `ppo` (AB-Mapper's).
        "loss": config.loss,
        "env": spec["env"],
        "seed": spec["seed"],
        "budget": spec["budget"],
        "budget_unit": spec["budget_unit"],
        "iterations": last["iteration"],
        "env_steps": last["env_steps"],
        "episodes": last["episodes"],
        "agent_steps": agent_steps,
        "train_s": train_s,
        "agent_steps_per_s": agent_steps / train_s if train_s > 0 else math.nan,
        "train_success_rate": last["success_rate"],
        "checkpoint": checkpoint,
        "yaml": spec["yaml_path"],
        "curve": curve,
    }


def train_and_evaluate(spec: dict[str, Any]) -> dict[str, Any]:
    """Trains one run to its budget (unless `train.json` says it was), then plays it held out.

    Args:
        spec: `RunSpec` fields plus `run_id`, `budget`, `budget_unit`, `held_out` (a
            `HeldOut` as a dict, with `actions`), `result_path`.

    Returns:
        The result dict written to `result_path`: `train.json`'s fields, `held_out` and
        `eval` (action mode -> `held_out.play`'s summary).
    """
    import torch

    import rllib_abmapper
    from rllib_abmapper.policies.checkpoint import CheckpointPolicy

    torch.set_num_threads(1)
    rllib_abmapper.register()
    result_path = Path(spec["result_path"])
    run_dir = result_path.parent
    run_dir.mkdir(parents=True, exist_ok=True)
    train_path = run_dir / TRAIN_FILE
    trained = load_result(train_path)
    if trained is None or not Path(trained.get("checkpoint", "")).is_dir():
        trained = _train(spec, run_dir)
        write_json_atomic(train_path, trained)  # complete or absent
    held = dict(spec["held_out"])
    held_out = HeldOut(
        map_seeds=tuple(held["map_seeds"]),
        episodes=held["episodes"],
        seed=held["seed"],
        actions=tuple(held["actions"]),
    )
    evals = {}
    for actions in held_out.actions:
        evals[actions] = play(
            lambda actions=actions: CheckpointPolicy(
                trained["checkpoint"], greedy=actions == "greedy", seed=held_out.seed
            ),
            spec["env_config"],
            held_out,
        )
    out = {**trained, "held_out": held_out.as_dict(), "eval": evals}
    write_json_atomic(result_path, out)
    return out


def _trial(config: dict[str, Any]) -> None:
    """The Tune function trainable: one run of the sweep."""
    out = train_and_evaluate(config["run"])
    from ray import tune

    tune.report({f"eval_{a}_success_rate": e["success_rate"] for a, e in out["eval"].items()})


def _trial_resources(config: dict[str, Any]) -> Any:
    """The run's algorithm's own request (1 CPU for algorithm + local learner, 1 per runner)."""
    from ray.tune.registry import get_trainable_cls

    import rllib_abmapper

    rllib_abmapper.register()
    spec = config["run"]
    return get_trainable_cls(spec["trainable"]).default_resource_request(spec["param_space"])


def run_sweep(sweep: Sweep, *, address: str | None = None, num_cpus: int | None = None) -> int:
    """Trains the runs that have no result yet, as trials of one Tune experiment.

    Returns:
        The number of runs that failed (no result file afterwards).
    """
    done = finished_runs(sweep)
    todo = [r for r in sweep.runs if r.run_id not in done]
    play_only = sum(
        1 for r in todo if load_result(sweep.result_path(r).with_name(TRAIN_FILE)) is not None
    )
    print(
        f"abmapper compare: {len(sweep.runs)} runs, {len(done)} already done, "
        f"{len(todo) - play_only} to train, {play_only} trained to play again (budget "
        f"{sweep.budget} {sweep.budget_unit} each) -> {sweep.out}",
        flush=True,
    )
    if not todo:
        return 0
    import ray
    from ray import tune

    from rllib_abmapper.cluster import start_ray

    start_ray(address, num_cpus)
    try:
        specs = [
            {
                **dataclasses.asdict(r),
                "run_id": r.run_id,
                "budget": sweep.budget,
                "budget_unit": sweep.budget_unit,
                "held_out": {**sweep.held_out.as_dict(), "actions": list(sweep.held_out.actions)},
                "result_path": str(sweep.result_path(r)),
            }
            for r in todo
        ]
        tuner = tune.Tuner(
            tune.with_resources(_trial, _trial_resources),
            param_space={"run": tune.grid_search(specs)},
            run_config=tune.RunConfig(
                name=f"compare-{time.strftime('%Y%m%d-%H%M%S')}",
                storage_path=str(sweep.out / "tune"),
                verbose=0,
                failure_config=tune.FailureConfig(max_failures=0),
            ),
        )
        grid = tuner.fit()
        for result in grid:
            if result.error is not None:
                print(f"abmapper compare: a run failed: {result.error}", file=sys.stderr)
    finally:
        ray.shutdown()
    return sum(1 for r in todo if load_result(sweep.result_path(r)) is None)
