"""The comparison sweep: which runs (method x environment x seed), and training each one.

`plan_sweep` checks everything before Ray starts; `run_sweep` trains the runs that have no
result file yet as trials of one Tune experiment; each trial (`train_and_evaluate`) trains,
saves a checkpoint and evaluates it on held-out episodes.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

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


#: Evaluation episode k of every run uses world seed EVAL_SEED + k (disjoint from training).
EVAL_SEED = 1_000_000


RESULT_FILE = "result.json"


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
    """

    method: str
    env: str
    seed: int
    trainable: str
    param_space: dict[str, Any]
    env_config: dict[str, Any]
    yaml_path: str

    @property
    def run_id(self) -> str:
        """`method__env__seedS`, the run's folder name."""
        return f"{self.method}__{self.env}__seed{self.seed}"


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A checked sweep: the runs and the settings every run shares."""

    runs: list[RunSpec]
    budget: int
    budget_unit: str
    eval_episodes: int
    greedy: bool
    out: Path

    def result_path(self, run: RunSpec) -> Path:
        """Where the run's `result.json` goes."""
        return self.out / "runs" / run.run_id / RESULT_FILE


def plan_sweep(
    methods: Sequence[str] | None,
    envs: Sequence[str] | None,
    seeds: Sequence[int | str] | None,
    budget: int,
    out: str | os.PathLike[str],
    *,
    budget_unit: str = "env_steps",
    eval_episodes: int = 20,
    greedy: bool = False,
    tuned_dir: str | os.PathLike[str] | None = None,
    num_cpus: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Sweep:
    """Checks every name and value and every run's config, before any Ray worker starts.

    `overrides` maps dotted config paths to values set in every run's tuned config, e.g.
    `{"model_config.mask_blocked_moves": "none"}`; they are checked like the YAML's own keys.

    Raises:
        ConfigError: a bad name (the allowed ones listed), budget, seed or tuned YAML, or a run
            that RLlib rejects or that needs more than `num_cpus`.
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
    if eval_episodes < 1:
        raise ConfigError(f"--eval-episodes: must be >= 1, got {eval_episodes}")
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
            for seed in seed_list:
                trial = dataclasses.replace(
                    exp,
                    config={**exp.config, "seed": seed},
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
                        env_config=dict(exp.config.get("env_config") or {}),
                        yaml_path=str(path),
                    )
                )
    return Sweep(runs, budget, budget_unit, eval_episodes, greedy, Path(out).expanduser().resolve())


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
    """The results of runs already done, by run id.

    Raises:
        ConfigError: a result in `out` was made with another budget (mixing them would compare
            methods on unequal budgets).
    """
    done = {}
    for run in sweep.runs:
        result = load_result(sweep.result_path(run))
        if result is None:
            continue
        if (result.get("budget"), result.get("budget_unit")) != (sweep.budget, sweep.budget_unit):
            raise ConfigError(
                f"--out {sweep.out}: run {run.run_id} was trained with budget "
                f"{result.get('budget')} {result.get('budget_unit')}, this sweep asks for "
                f"{sweep.budget} {sweep.budget_unit}; use another --out or the same budget"
            )
        done[run.run_id] = result
    return done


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


def train_and_evaluate(spec: dict[str, Any]) -> dict[str, Any]:
    """Trains one run to its budget, saves and evaluates it, writes its result file.

    Args:
        spec: `RunSpec` fields plus `budget`, `budget_unit`, `eval_episodes`, `greedy`,
            `result_path`.

    Returns:
        The result dict written to `result_path`.
    """
    import torch
    from ray import tune
    from ray.tune.registry import get_trainable_cls

    import rllib_abmapper
    from rllib_abmapper.evaluation import evaluate
    from rllib_abmapper.policies.checkpoint import CheckpointPolicy

    torch.set_num_threads(1)
    rllib_abmapper.register()
    result_path = Path(spec["result_path"])
    run_dir = result_path.parent
    run_dir.mkdir(parents=True, exist_ok=True)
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
    start = time.perf_counter()
    policy = CheckpointPolicy(checkpoint, greedy=spec["greedy"], seed=EVAL_SEED)
    report = evaluate(spec["env_config"], policy, spec["eval_episodes"], EVAL_SEED)
    summary = report.summary()
    last = curve[-1]
    agent_steps = last["env_steps"] * team_size
    out = {
        "run_id": spec["run_id"],
        "method": spec["method"],
        # The learner column: `actor_critic` (each method's paper loss) or `ppo` (AB-Mapper's).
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
        "eval_success_rate": summary["success_rate"]["mean"],
        "eval_success_ci95": summary["success_rate"]["ci95"],
        "eval_collision_rate": summary["collision_rate"]["mean"],
        "eval_extra_time": summary["extra_time"]["mean"],
        "eval_episodes": spec["eval_episodes"],
        "eval_actions": "greedy" if spec["greedy"] else "sampled",
        "eval_s": time.perf_counter() - start,
        "checkpoint": checkpoint,
        "yaml": spec["yaml_path"],
        "curve": curve,
    }
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1, allow_nan=True))
    os.replace(tmp, result_path)  # atomic: a result file is complete or absent
    return out


def _trial(config: dict[str, Any]) -> None:
    """The Tune function trainable: one run of the sweep."""
    out = train_and_evaluate(config["run"])
    from ray import tune

    tune.report({"eval_success_rate": out["eval_success_rate"]})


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
    print(
        f"abmapper compare: {len(sweep.runs)} runs, {len(done)} already done, {len(todo)} to "
        f"train (budget {sweep.budget} {sweep.budget_unit} each) -> {sweep.out}",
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
                "eval_episodes": sweep.eval_episodes,
                "greedy": sweep.greedy,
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
