"""The held-out evaluation that ends `abmapper train` when a tuned YAML asks for it.

```yaml
abmapper-crowded-1:
  final_evaluation: {episodes: 100, map_seeds: [100, 101, 102, 103, 104], seed: 50000,
                     baseline: lra_star}
```

After training, the experiment's final checkpoint plays `episodes` episodes (world seeds
`seed`, `seed + 1`, ...) on each generated map `map_seed` of `map_seeds`, maps the policy never
trained on, and the baseline plays the same episodes. Both are printed with 95% intervals over
all episodes, with the paired difference, and with the `abmapper evaluate` commands that rerun
each (one command per map; a fresh policy per map, seeded with `seed`, as the command does, so
each map's numbers are what the command prints). The evaluation world is the training world
(`env_config`) with `set:` applied, minus the keys that change rewards or training only
(`TRAINING_ONLY`). The results go to `<experiment folder>/final_evaluation.json`, rewritten after
every map.

Keys (defaults in `DEFAULTS`): `episodes` (per map, >= 1), `map_seeds` (distinct ints >= 0, not
the training `map_seed`), `seed` (>= 0), `baseline` (a classical policy of `abmapper evaluate
--policy`, or null for none), `greedy` (false: sampled actions), `shield` (`none`: the learned
team acts alone and an `lra_star` baseline yields, its default; `yield` or `pibt`: both act
through that shield, the `--shield` of `abmapper evaluate`), `shield_priority` (`slack`, or
`stuck`: the `--shield-priority` of the `lra_star` baseline with `shield: pibt`),
`reroute_after` (0, or K >= 1: its `--reroute-after`), `yield_conflicts` (false; true is the old
spelling of `shield: yield`), `set` (env_config overrides of the evaluation).
`check_final_evaluation` checks them before Ray starts (called by `tuned_yaml`);
`run_final_evaluations` runs them after training (called by `abmapper train`).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from rllib_abmapper.env.config import ConfigError, make_env_config
from rllib_abmapper.env.episode_sampling import SAMPLING_KEY
from rllib_abmapper.evaluation import EvaluationReport, Policy, evaluate, mean_ci95
from rllib_abmapper.policies.shielding import SHIELDS

__all__ = [
    "BASELINES",
    "DEFAULTS",
    "TRAINING_ONLY",
    "FinalEvaluation",
    "check_final_evaluation",
    "rerun_command",
    "run_final_evaluation",
    "run_final_evaluations",
]

#: The keys of `final_evaluation:` and their defaults.
DEFAULTS: dict[str, Any] = {
    "episodes": 100,
    "map_seeds": [100, 101, 102, 103, 104],
    "seed": 50000,
    "baseline": "lra_star",
    "greedy": False,
    "shield": "none",
    "shield_priority": "slack",
    "reroute_after": 0,
    "yield_conflicts": False,
    "set": {},
}
#: Who chooses first in an `lra_star` baseline's PIBT shield (`abmapper evaluate --shield-priority`).
SHIELD_PRIORITIES = ("slack", "stuck")
#: Classical policies a baseline can name (those of `abmapper evaluate --policy`).
BASELINES = ("lra_star", "lra_star_no_yield", "random")
#: env_config keys that change rewards or what training sees, not the episodes: left out of the
#: evaluation world so that the printed commands stay short and run exactly the same episodes.
TRAINING_ONLY = ("rewards", "expert_actions", "seed")
#: The env whose checkpoints `CheckpointPolicy` plays.
TEAM_ENV = "abmapper_team"
RESULT_FILE = "final_evaluation.json"


@dataclass(frozen=True)
class FinalEvaluation:
    """A checked `final_evaluation:` of one experiment.

    Attributes:
        episodes: episodes per map.
        map_seeds: the held-out generated maps.
        seed: episode `k` of every map is the world reset with seed `seed + k`.
        baseline: a `BASELINES` name, or None.
        greedy: the learned policy takes its most likely actions (else it samples).
        shield: the shield the learned team (and an `lra_star` baseline, unless `none`) acts
            through: `none`, `yield` or `pibt` (`policies.shielding.SHIELDS`).
        shield_priority: who chooses first in the `lra_star` baseline's PIBT shield.
        reroute_after: the `lra_star` baseline's reroute around standing obstacles (0: off).
        env_config: the evaluation world without `map_seed` (the training one, `set:` applied,
            `TRAINING_ONLY` keys removed).
    """

    episodes: int
    map_seeds: tuple[int, ...]
    seed: int
    baseline: str | None
    greedy: bool
    shield: str
    env_config: dict[str, Any] = field(default_factory=dict)
    shield_priority: str = "slack"
    reroute_after: int = 0

    def world(self, map_seed: int) -> dict[str, Any]:
        """The env_config of the evaluation on map `map_seed`."""
        return {**self.env_config, "map_seed": map_seed}


def _is_int(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def check_final_evaluation(
    raw: Any,
    env: str | None,
    env_config: Any,
    search: bool,
    where: str,
    errors: list[str],
) -> FinalEvaluation | None:
    """Checks an experiment's `final_evaluation:` (before Ray starts); problems go to `errors`.

    Args:
        raw: the value of the key as the YAML holds it.
        env: the experiment's env name.
        env_config: the experiment's `config.env_config`.
        search: the experiment trains several trials (a search space, `num_samples` > 1).
        where: the message prefix, e.g. `file.yaml: experiment 'x': final_evaluation`.
        errors: one line per problem is appended, naming the key and the allowed values.

    Returns:
        The checked evaluation, or None where it has a problem.
    """
    before = len(errors)
    if not isinstance(raw, Mapping):
        errors.append(f"{where}: expected a mapping with keys {', '.join(DEFAULTS)}, got {raw!r}")
        return None
    errors.extend(
        f"{where}: unknown key {key!r}; allowed: {', '.join(DEFAULTS)}"
        for key in raw
        if key not in DEFAULTS
    )
    spec = {**DEFAULTS, **raw}
    episodes, seeds, seed = spec["episodes"], spec["map_seeds"], spec["seed"]
    if not _is_int(episodes, 1):
        errors.append(f"{where}.episodes: expected an integer >= 1, got {episodes!r}")
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(_is_int(s, 0) for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        errors.append(
            f"{where}.map_seeds: expected a list of distinct integers >= 0, got {seeds!r}"
        )
        seeds = []
    if not _is_int(seed, 0):
        errors.append(f"{where}.seed: expected an integer >= 0, got {seed!r}")
    baseline = spec["baseline"]
    if baseline is not None and baseline not in BASELINES:
        errors.append(
            f"{where}.baseline: unknown policy {baseline!r}; allowed: "
            f"{', '.join(BASELINES)}, or null for none"
        )
    errors.extend(
        f"{where}.{key}: expected true or false, got {spec[key]!r}"
        for key in ("greedy", "yield_conflicts")
        if not isinstance(spec[key], bool)
    )
    shield = spec["shield"]
    if shield not in SHIELDS:
        errors.append(f"{where}.shield: unknown shield {shield!r}; allowed: {', '.join(SHIELDS)}")
    elif spec["yield_conflicts"] is True:
        if shield not in ("none", "yield"):
            errors.append(
                f"{where}.yield_conflicts: true is shield: yield, but shield is {shield!r}; "
                "give one of the two"
            )
        shield = "yield"
    priority, reroute = spec["shield_priority"], spec["reroute_after"]
    if priority not in SHIELD_PRIORITIES:
        errors.append(
            f"{where}.shield_priority: unknown priority {priority!r}; allowed: "
            f"{', '.join(SHIELD_PRIORITIES)}"
        )
    if not _is_int(reroute, 0):
        errors.append(f"{where}.reroute_after: expected an integer >= 0 (0: off), got {reroute!r}")
    for key, used in (("shield_priority", priority == "stuck"), ("reroute_after", reroute)):
        # As `abmapper evaluate`: the options of LRA*'s PIBT shield, not of the learned team's.
        if used and (shield != "pibt" or baseline != "lra_star"):
            errors.append(
                f"{where}.{key}: for baseline: lra_star with shield: pibt only; got baseline: "
                f"{baseline}, shield: {shield}"
            )
    overrides = spec["set"]
    if not isinstance(overrides, Mapping):
        errors.append(f"{where}.set: expected a mapping of env_config keys, got {overrides!r}")
        overrides = {}
    elif "map_seed" in overrides:
        errors.append(
            f"{where}.set.map_seed: the maps are map_seeds; allowed: other env_config keys"
        )
    if env != TEAM_ENV:
        errors.append(
            f"{where}: plays checkpoints of the team env; env is {env!r}, allowed: {TEAM_ENV}"
        )
    if search:
        errors.append(
            f"{where}: evaluates the one policy an experiment trains; this one is a search "
            "(num_samples > 1 or a search space in config): drop final_evaluation and run "
            "`abmapper evaluate` on the best trial's checkpoint"
        )
    if len(errors) > before or not isinstance(env_config, Mapping):
        # A malformed env_config is reported by its own check.
        return None
    try:
        train_map = make_env_config(env_config)
    except ConfigError:
        return None  # reported by the env_config check
    world = {k: v for k, v in {**env_config, **overrides}.items() if k not in TRAINING_ONLY}
    world.pop("map_seed", None)
    if train_map.map_file is not None or train_map.map_ascii is not None:
        source = "map_file" if train_map.map_file is not None else "map_ascii"
        errors.append(
            f"{where}.map_seeds: pick generated maps, but the env reads its map from {source}; "
            "drop final_evaluation or train on a generated map"
        )
        return None
    if world.get(SAMPLING_KEY) is not None:
        errors.append(
            f"{where}: plays one fixed setting, but the training env draws its settings per "
            f"episode (env_config.{SAMPLING_KEY}); evaluate one team size and map family at a "
            f"time: set: {{{SAMPLING_KEY}: null, num_agents: 35, map_generator: maze}} (values "
            "it draws from)"
        )
        return None
    if world.get("tasks") == "lifelong":  # no preset sets tasks
        errors.append(
            f"{where}: compares one-shot success rates, but the evaluation world has tasks: "
            "lifelong; drop final_evaluation (abmapper evaluate --set tasks=lifelong reports "
            "throughput) or set: {tasks: one_shot}"
        )
        return None
    if train_map.map_seed in seeds:
        errors.append(
            f"{where}.map_seeds: {train_map.map_seed} is the map the policy trains on; "
            "held-out maps must differ from env_config.map_seed"
        )
    try:
        for map_seed in seeds:
            make_env_config({**world, "map_seed": map_seed})
    except ConfigError as err:
        # One line per bad field (make_env_config heads a list of them with one line).
        problems = [line.strip() for line in str(err).splitlines()]
        errors.extend(f"{where}.set: {p}" for p in problems if p and not p.endswith("config:"))
    if len(errors) > before:
        return None
    return FinalEvaluation(
        episodes=episodes,
        map_seeds=tuple(seeds),
        seed=seed,
        baseline=baseline,
        greedy=spec["greedy"],
        shield=shield,
        env_config=world,
        shield_priority=priority,
        reroute_after=reroute,
    )


def _executable() -> str:
    """How the user runs `abmapper`: its bare name where that is what PATH finds, else as typed."""
    typed = sys.argv[0] if sys.argv and sys.argv[0] else "abmapper"
    if os.path.basename(typed) != "abmapper":
        return "abmapper"
    found = shutil.which("abmapper")
    if found and os.path.realpath(found) == os.path.realpath(typed):
        return "abmapper"
    return typed


def _yaml_value(value: Any) -> str:
    """`value` as a `--set` value: one-line YAML that `yaml.safe_load` reads back as `value`."""
    text = yaml.safe_dump(value, default_flow_style=True, width=sys.maxsize).strip()
    return text.removesuffix("\n...").strip()


def _display_path(path: Path) -> str:
    """`path` relative to the working directory when it lies inside it (as the README writes)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def rerun_command(
    evaluation: FinalEvaluation, policy: str, map_seed: int | str, checkpoint: Path | None = None
) -> str:
    """The `abmapper evaluate` command that plays one map of the evaluation.

    Args:
        evaluation: the checked evaluation.
        policy: "checkpoint" (then `checkpoint` is played) or a `BASELINES` name.
        map_seed: the map, or a shell word such as `$m`.
        checkpoint: the checkpoint folder.
    """
    world = dict(evaluation.env_config)
    scenario = world.pop("scenario", "crowded_1")
    words = [_executable(), "evaluate"]
    if policy == "checkpoint":
        words.append(_display_path(checkpoint) if checkpoint is not None else "CHECKPOINT")
    else:
        words += ["--policy", policy]
    words += ["--scenario", scenario, "--episodes", str(evaluation.episodes)]
    words += ["--seed", str(evaluation.seed)]
    if policy == "checkpoint":
        words += ["--greedy"] if evaluation.greedy else []
    if evaluation.shield != "none" and policy in ("checkpoint", "lra_star"):
        words += ["--shield", evaluation.shield]
    if policy == "lra_star":
        if evaluation.shield_priority != "slack":
            words += ["--shield-priority", evaluation.shield_priority]
        if evaluation.reroute_after:
            words += ["--reroute-after", str(evaluation.reroute_after)]
    for key, value in world.items():
        words += ["--set", f"{key}={_yaml_value(value)}"]
    line = " ".join(shlex.quote(w) for w in words)
    # `$m` stays unquoted so that the shell loop of `format_report` substitutes it.
    return f"{line} --set map_seed={map_seed}"


def _checkpoint_of(module_dir: Path) -> Path:
    """The checkpoint folder holding an RLModule folder (`.../learner_group/learner/...`)."""
    for parent in module_dir.parents:
        if (parent / "learner_group").is_dir():
            return parent
    return module_dir


def _rate(report: EvaluationReport) -> tuple[float, float]:
    s = report.summary()["success_rate"]
    return 100 * s["mean"], 100 * s["ci95"]


def _paired(a: EvaluationReport, b: EvaluationReport) -> tuple[float, float]:
    """Mean and 95% interval, in points, of the per-episode success difference `a - b`."""
    d = [
        100 * (x["success_rate"] - y["success_rate"])
        for x, y in zip(a.episodes, b.episodes, strict=True)
    ]
    return mean_ci95(d)


def format_report(
    name: str,
    evaluation: FinalEvaluation,
    checkpoint: Path,
    reports: Mapping[str, EvaluationReport],
    per_map: Mapping[str, Sequence[float]],
) -> str:
    """The printed comparison: one row per policy, the paired difference, the rerun commands."""
    seeds = evaluation.map_seeds
    n = evaluation.episodes
    actions = "greedy" if evaluation.greedy else "sampled"
    heading = (
        f"final evaluation of {name}: {len(seeds)} held-out maps (map_seed "
        f"{' '.join(map(str, seeds))}) x {n} episodes (seeds {evaluation.seed}-"
        f"{evaluation.seed + n - 1}), {actions} actions, the same episodes for every policy"
    )
    columns = f"{'policy':<34}{'success (95% CI)':>20}{'collision rate':>16}{'extra time':>12}"
    lines = [heading, f"  world: {evaluation.env_config}", f"  {columns}   success per map"]
    for label, report in reports.items():
        s = report.summary()
        rate, ci = _rate(report)
        maps = " ".join(f"{100 * v:.1f}" for v in per_map[label])
        lines.append(
            f"  {label:<34}{f'{rate:.2f}% +- {ci:.2f}':>20}"
            f"{100 * s['collision_rate']['mean']:>15.2f}%{s['extra_time']['mean']:>12.3f}   {maps}"
        )
    labels = list(reports)
    if len(labels) == 2:
        diff, ci = _paired(reports[labels[0]], reports[labels[1]])
        lines.append(
            f"  learned - {evaluation.baseline}, paired over the same episodes: "
            f"{diff:+.2f} +- {ci:.2f} points"
        )
    lines.append("rerun each (one map per command; the lines above pool all maps):")
    loop = f"for m in {' '.join(map(str, seeds))}; do "
    lines.append(f"  {loop}{rerun_command(evaluation, 'checkpoint', '$m', checkpoint)}; done")
    if evaluation.baseline is not None:
        lines.append(f"  {loop}{rerun_command(evaluation, evaluation.baseline, '$m')}; done")
    return "\n".join(lines)


def _baseline_policy(evaluation: FinalEvaluation) -> Policy:
    """The baseline, built as `abmapper evaluate` builds it from the printed command."""
    from rllib_abmapper.evaluation import RandomPolicy
    from rllib_abmapper.policies.lra_star import LRAStarPolicy

    name, seed, shield = evaluation.baseline, evaluation.seed, evaluation.shield
    if name == "random":
        return RandomPolicy(seed=seed)
    if evaluation.shield_priority != "slack" or evaluation.reroute_after:
        from rllib_abmapper.policies.guided_pibt import GuidedPIBTPolicy

        return GuidedPIBTPolicy(
            priority=evaluation.shield_priority, reroute_after=evaluation.reroute_after
        )
    if name == "lra_star" and shield != "none":
        return LRAStarPolicy(shield=shield, seed=seed)
    return LRAStarPolicy(yield_to_priority=name == "lra_star", seed=seed)


def run_final_evaluation(
    name: str,
    evaluation: FinalEvaluation,
    checkpoint: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    stream: TextIO | None = None,
) -> dict[str, Any]:
    """Plays the checkpoint and the baseline on every held-out map and prints the comparison.

    Args:
        name: the experiment, for the heading.
        evaluation: the checked `final_evaluation:`.
        checkpoint: a checkpoint, trial or experiment folder (its newest checkpoint is played).
        out_dir: where `final_evaluation.json` is written (rewritten after every map), or None.
        stream: where the comparison is printed (stdout by default).

    Returns:
        What the JSON file holds: the checkpoint, the settings, each policy's summary and its
        per-map success rates and per-episode metrics.
    """
    from rllib_abmapper.policies.checkpoint import CheckpointPolicy, find_module_dir

    stream = stream or sys.stdout
    seed = evaluation.seed
    ckpt_dir = _checkpoint_of(find_module_dir(checkpoint))

    def learned() -> Policy:
        return CheckpointPolicy(
            ckpt_dir,
            greedy=evaluation.greedy,
            seed=seed,
            shield=evaluation.shield,
        )

    makers: dict[str, Callable[[], Policy]] = {f"learned ({ckpt_dir.name})": learned}
    if evaluation.baseline is not None:
        makers[evaluation.baseline] = lambda: _baseline_policy(evaluation)
    reports = {label: EvaluationReport() for label in makers}
    per_map: dict[str, list[float]] = {label: [] for label in makers}
    result: dict[str, Any] = {
        "experiment": name,
        "checkpoint": str(ckpt_dir),
        "settings": {**asdict(evaluation), "map_seeds": list(evaluation.map_seeds)},
        "maps_done": [],
    }
    path = Path(out_dir) / RESULT_FILE if out_dir is not None else None
    start = time.perf_counter()
    print(
        f"final evaluation: playing {ckpt_dir}"
        f"{f' and {evaluation.baseline}' if evaluation.baseline else ''} on "
        f"{len(evaluation.map_seeds)} held-out maps x {evaluation.episodes} episodes ...",
        file=stream,
        flush=True,
    )
    for map_seed in evaluation.map_seeds:
        for label, make in makers.items():
            # A fresh policy per map, seeded as `abmapper evaluate --seed` seeds it, so each
            # map's numbers are those of its printed command.
            report = evaluate(evaluation.world(map_seed), make(), evaluation.episodes, seed)
            reports[label].episodes += report.episodes
            reports[label].agent_steps += report.agent_steps
            reports[label].seconds += report.seconds
            per_map[label].append(report.summary()["success_rate"]["mean"])
        result["maps_done"].append(map_seed)
        result["policies"] = {
            label: {
                "summary": r.summary(),
                "success_per_map": per_map[label],
                "episodes": r.episodes,
            }
            for label, r in reports.items()
        }
        if path is not None:
            _write_json(path, result)
    text = format_report(name, evaluation, ckpt_dir, reports, per_map)
    print(text, file=stream)
    saved = f"; written to {path}" if path is not None else ""
    print(f"  ({time.perf_counter() - start:.0f} s{saved})", file=stream, flush=True)
    return result


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Writes `data` as strict JSON (nan and inf as null), atomically."""

    def plain(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(plain(data), indent=1, allow_nan=False))
    os.replace(tmp, path)


def run_final_evaluations(
    experiments: Sequence[Any], storage_path: str | os.PathLike[str], trained: bool = True
) -> None:
    """Runs the `final_evaluation` of every experiment that has one, on its final checkpoint.

    Args:
        experiments: the `tuned_yaml.Experiment`s that were trained.
        storage_path: the `--storage-path` they were trained into (each in `<path>/<name>`).
        trained: False when a trial failed: nothing is evaluated (its checkpoint is not final).
    """
    if not trained:
        return
    for exp in experiments:
        evaluation = getattr(exp, "final_evaluation", None)
        if evaluation is None:
            continue
        if exp.num_samples > 1:
            print(
                f"abmapper: final evaluation of {exp.name} skipped: it trained {exp.num_samples} "
                "trials (--num-samples); run `abmapper evaluate` on the best trial's checkpoint",
                file=sys.stderr,
            )
            continue
        exp_dir = Path(storage_path) / exp.name
        run_final_evaluation(exp.name, evaluation, exp_dir, out_dir=exp_dir)
