"""The `rllib` command: the removed RLlib CLI's surface, routed to `abmapper train` / `evaluate`.

    rllib train file tuned.yaml --stop-iters 1        # = abmapper train tuned.yaml --stop-iters 1
    rllib train -f tuned.yaml
    rllib train --algo PPO --env CartPole-v1 --stop '{"training_iteration": 30}'
    rllib evaluate CHECKPOINT --episodes 100
    rllib example list --filter crowded
    rllib example get abmapper/debug_tiny              # prints the YAML
    rllib example run abmapper/debug_tiny --stop-iters 1

Every form becomes an `abmapper` argv run by `rllib_abmapper.cli.main`, so its checks before Ray
starts, its progress lines and its exit codes (0 done, 1 a trial failed, 2 bad input) are the
same. `train --algo` writes the experiment it builds as a tuned YAML beside the results
(`STORAGE_PATH/NAME.yaml`) and trains that file. Historical options that have no meaning on
RLlib 2.60's new API stack are declared, so each gets a one-line error saying why instead of an
unknown-option usage dump; `--help` of each subcommand lists them.

Longer than 500 lines on purpose: it declares the historical options one by one (kept, mapped or
refused with a reason), which is most of its length; the work is `abmapper`'s.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import shlex
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

from rllib_abmapper import cli
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.names import ALGORITHM_NAMES, ENV_NAMES
from rllib_abmapper.team_form import TEAM_ID

#: The tuned YAMLs shipped with the package; `rllib example` ids are `<folder>/<file stem>`.
TUNED_DIR = Path(__file__).resolve().parent / "tuned_examples"

MODULE_ID = TEAM_ID

#: `(option strings, nargs, why)` of historical options that are not kept.
_NotKeptTable = tuple[tuple[tuple[str, ...], int, str], ...]

_RAY_START = "start Ray with `ray start` (its options) and give --ray-address"

#: Historical `rllib train` options that are not kept.
TRAIN_NOT_KEPT: _NotKeptTable = (
    (("--ray-num-gpus",), 1, "Ray finds the GPUs; ask in --config (num_gpus_per_learner)"),
    (("--ray-num-nodes",), 1, f"it emulated a cluster for debugging; {_RAY_START}"),
    (("--ray-object-store-memory",), 1, _RAY_START),
    (("--ray-ui",), 0, f"the dashboard stays off; {_RAY_START}"),
    (("--local-mode",), 0, "Ray deprecated it; debug with num_env_runners: 0 in --config"),
    (("--upload-dir",), 1, "results stay under --storage-path; sync that folder yourself"),
    (("--restore",), 1, "it seeded a new run from one checkpoint; --resume continues a run"),
    (("--resources-per-trial",), 1, "RLlib derives them from the config (num_env_runners, ...)"),
    (("--scheduler", "--scheduler-config"), 1, "a tuned YAML's tune_config: {scheduler: ...}"),
    (("--queue-trials",), 0, "Tune queues trials that do not fit by itself"),
    (("-v", "--log-info", "-vv", "--log-debug"), 0, "set log_level in --config"),
    (("--trace", "--eager", "--torch"), 0, "TensorFlow-era switches; the new API stack is torch"),
)

#: Historical `rllib evaluate` options that are not kept.
EVALUATE_NOT_KEPT: _NotKeptTable = (
    (("--steps",), 1, "episodes run to their end; give --episodes"),
    (("--render", "--video-dir"), 0, "write a GIF of the first episode with --gif FILE"),
    (("--save-info", "--use-shelve"), 0, "pickle/shelve files run code when read; --out is JSON"),
    (("--track-progress",), 0, "the summary prints at the end; --out writes JSON"),
    (("--local-mode",), 0, "Ray deprecated it; evaluation runs without Ray"),
)

_FRAMEWORKS_GONE = ("tf", "tf2", "tfe")


class _NotKept(argparse.Action):
    """A historical option this CLI declares only to refuse it with its reason."""

    def __init__(self, option_strings: list[str], dest: str, why: str = "", **kwargs: Any):
        kwargs.update(default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)
        self.why = why

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None):
        raise ConfigError(f"{option_string}: an option of the old RLlib CLI not kept: {self.why}")


class _Forward(argparse.Action):
    """Records an option as typed (or under `forward_as`) for the `abmapper` argv."""

    def __init__(self, option_strings: list[str], dest: str, forward_as: str = "", **kwargs):
        kwargs.setdefault("default", argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)
        self.forward_as = forward_as

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None):
        values = [] if values is None else [values] if isinstance(values, str) else list(values)
        tokens = [self.forward_as or option_string, *values]
        namespace.forward = [*getattr(namespace, "forward", []), *tokens]


def _abmapper_subparser(name: str) -> argparse.ArgumentParser:
    parser = cli.build_parser()
    # argparse keeps subparsers in a private field; reading it is the only way to reuse the
    # options of `abmapper train/evaluate` as they are defined there (and as they change).
    return parser._subparsers._group_actions[0].choices[name]  # type: ignore[union-attr]


def _add_forwarded(p: argparse.ArgumentParser, source: str, skip: Sequence[str] = ()) -> None:
    """Declares every option of `abmapper SOURCE` on `p`, to be passed on unchanged."""
    group = p.add_argument_group(f"options of `abmapper {source}`, passed on unchanged")
    for action in _abmapper_subparser(source)._actions:
        opts = [o for o in action.option_strings if o not in ("-h", "--help")]
        if not opts or action.dest in skip:
            continue
        default = action.default
        hidden = default in (None, False, argparse.SUPPRESS) or "default" in (action.help or "")
        shown = "" if hidden else f" (default {default})"
        group.add_argument(
            *opts,
            action=_Forward,
            nargs=action.nargs,
            choices=action.choices,
            metavar=action.metavar or (None if action.nargs == 0 else action.dest.upper()),
            help=(action.help or "") + shown,
        )


def _add_not_kept(p: argparse.ArgumentParser, table: _NotKeptTable) -> None:
    for opts, nargs, why in table:
        for opt in opts:
            p.add_argument(opt, action=_NotKept, nargs=nargs, why=why)


def _not_kept_text(table: _NotKeptTable) -> str:
    lines = [f"  {', '.join(opts)}: {why}" for opts, _, why in table]
    return "not kept from the old RLlib CLI (each is an error saying so):\n" + "\n".join(lines)


# --------------------------------------------------------------------------- tuned examples


def example_paths() -> dict[str, Path]:
    """The shipped tuned YAMLs by example id (`abmapper/debug_tiny`), sorted by id."""
    paths = {f"{p.parent.name}/{p.stem}": p for p in TUNED_DIR.glob("*/*.yaml")}
    return dict(sorted(paths.items()))


def find_example(example_id: str) -> Path:
    """The YAML of one example id.

    Raises:
        ConfigError: an unknown id, with a did-you-mean and how to list them.
    """
    paths = example_paths()
    if example_id in paths:
        return paths[example_id]
    close = difflib.get_close_matches(example_id, list(paths), n=3, cutoff=0.5)
    raise ConfigError(
        f"example: unknown id {example_id!r}"
        + (f"; did you mean {' or '.join(map(repr, close))}?" if close else "")
        + " `rllib example list` lists them"
    )


def _describe(path: Path) -> str:
    """`ABMapper on abmapper_team/tiny: <first comment line>` (the file is read, not run)."""
    text = path.read_text(encoding="utf-8")
    comment = []
    for line in text.splitlines():
        if not line.startswith("#") or line.startswith("#   "):  # the usage lines end it
            break
        comment.append(line.lstrip("#").strip())
    # The opening comment's first sentence: what the example reaches.
    expect = re.split(r"(?<=[.;])\s", " ".join(comment).removeprefix("Expect: "))[0]
    data = yaml.safe_load(text)
    spec = next(iter(data.values()), None) if isinstance(data, dict) and data else None
    spec = spec if isinstance(spec, dict) else {}
    env_config = (spec.get("config") or {}).get("env_config") or {}
    scenario = env_config.get("scenario", "?") if isinstance(env_config, dict) else "?"
    return f"{spec.get('run', '?')} on {spec.get('env', '?')}/{scenario}: {expect}"


def cmd_example(args: argparse.Namespace) -> int:
    """`rllib example list|get|run`."""
    if args.example_command == "list":
        needle = (args.filter or "").lower()
        shown = {k: p for k, p in example_paths().items() if needle in k.lower()}
        if not shown:
            raise ConfigError(f"example list --filter {args.filter!r}: no example id contains it")
        width = max(map(len, shown))
        for example_id, path in shown.items():
            print(f"{example_id:<{width}}  {_describe(path)}")
        return 0
    path = find_example(args.example_id)
    if args.example_command == "get":
        print(path.read_text(encoding="utf-8"), end="")
        return 0
    return cli.main(["train", str(path), *getattr(args, "forward", [])])


# --------------------------------------------------------------------------- train


def parse_mapping(text: str, flag: str) -> dict[str, Any]:
    """A `--config`/`--stop` value: inline JSON or YAML, or a .json/.yaml file holding one.

    Args:
        text: what the user typed.
        flag: the option, for messages.

    Returns:
        The mapping, read as JSON, else with `yaml.safe_load` (neither runs code).

    Raises:
        ConfigError: one line: not JSON/YAML (with the line and column), or not a mapping.
    """
    source = text
    if text.strip().endswith((".json", ".yaml", ".yml")) and "{" not in text:
        try:
            source = Path(text.strip()).expanduser().read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"{flag} {text!r}: cannot read: {err.strerror}") from None
    try:
        # JSON first, as the old CLI read it: PyYAML would read `1e-05` as a string.
        value = json.loads(source)
    except ValueError:
        value = _yaml_mapping(source, flag)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(
            f"{flag}: expected a JSON/YAML mapping such as '{{\"training_iteration\": 10}}', "
            f"got {value!r}"
        )
    return value


def _yaml_mapping(source: str, flag: str) -> Any:
    try:
        return yaml.safe_load(source)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or type(err).__name__
        raise ConfigError(f"{flag}: not valid JSON or YAML{where}: {problem}") from None


def _experiment_name(algo: str, env: str | None) -> str:
    name = f"{algo}-{env}" if env else algo
    return re.sub(r"[^a-z0-9_.-]+", "-", name.lower()).strip("-") or "default"


def _fit_stock_algorithm(algo: str, env: str, config: dict[str, Any]) -> None:
    """What an RLlib algorithm's default RLModule needs on this package's envs, set in `config`.

    Raises:
        ConfigError: the team env (its `Dict` observation has no default encoder), or the
            per-agent env with `flatten_observations: false`.
    """
    if env == ENV_NAMES["team"]:
        raise ConfigError(
            f"--env {env}: {algo}'s default RLModule has no encoder for its Dict observation "
            f"(grid, vector, positions, alive); use --env {ENV_NAMES['per_agent']} (one agent "
            f"per robot, flat observations) or an algorithm of this package: "
            + ", ".join(ALGORITHM_NAMES)
        )
    env_config = config.setdefault("env_config", {})
    if isinstance(env_config, dict):
        if env_config.get("flatten_observations", True) is not True:
            raise ConfigError(
                f"--config env_config.flatten_observations: {algo}'s default RLModule needs "
                f"flat observations on {env}; allowed: true"
            )
        env_config["flatten_observations"] = True
    if not {"policies", "multiagent"} & set(config):
        config["policies"] = ["shared"]
        config["policy_mapping_fn"] = {
            "type": "rllib_abmapper.tuned_yaml.MapAllAgentsTo",
            "module_id": "shared",
        }


def experiment_from_flags(args: argparse.Namespace) -> dict[str, Any]:
    """The tuned-YAML experiment (`{name: {run:, env:, stop:, ...}}`) of `train --algo`.

    An algorithm of RLlib's on `abmapper_per_agent` gets what its default RLModule needs there:
    `env_config.flatten_observations: true` and, unless `--config` sets `policies`, one module
    every agent maps to (`policies: [shared]`, `MapAllAgentsTo`).

    Raises:
        ConfigError: `--config`/`--stop` is not a mapping, or the algorithm cannot run the env.
    """
    config = parse_mapping(args.config, "--config") if args.config else {}
    stop = parse_mapping(args.stop, "--stop") if args.stop else {}
    if args.framework is not None:
        config.setdefault("framework", args.framework)
    env = args.env
    target = env or config.get("env")
    if target in ENV_NAMES.values() and args.algo not in ALGORITHM_NAMES:
        _fit_stock_algorithm(args.algo, target, config)
    checkpoint = {
        key: value
        for key, value in (
            ("checkpoint_frequency", args.checkpoint_freq),
            ("checkpoint_at_end", True if args.checkpoint_at_end else None),
            ("num_to_keep", args.keep_checkpoints_num),
            ("checkpoint_score_attribute", args.checkpoint_score_attr),
        )
        if value is not None
    }
    spec: dict[str, Any] = {"run": args.algo}
    if env is not None:
        spec["env"] = env
    if stop:
        spec["stop"] = stop
    if checkpoint:
        spec["checkpoint_config"] = checkpoint
    if config:
        spec["config"] = config
    return {args.experiment_name or _experiment_name(args.algo, env or config.get("env")): spec}


def _forwarded_value(forward: Sequence[str], option: str, default: str) -> str:
    values = [forward[i + 1] for i, token in enumerate(forward[:-1]) if token == option]
    return values[-1] if values else default


def write_experiment_yaml(data: dict[str, Any], storage_path: str, command: str) -> Path:
    """Checks `data` with the tuned-YAML loader, then writes it to `STORAGE_PATH/NAME.yaml`.

    A file already there is kept when it holds the same experiment (a `--resume`), and is not
    replaced by another one once a run of it exists (`STORAGE_PATH/NAME/`).

    Returns:
        The file written.

    Raises:
        ConfigError: what `abmapper train` would say of the same file, or the file of a run
            that exists holds another experiment; nothing is written.
    """
    from rllib_abmapper import tuned_yaml

    (name,) = data
    if not name or "/" in name or name.startswith("."):
        raise ConfigError(f"--experiment-name: {name!r} must name a folder, without '/'")
    path = Path(storage_path).expanduser().resolve() / f"{name}.yaml"
    tuned_yaml.parse_experiments(data, source=str(path))  # before anything is written
    body = yaml.safe_dump(data, default_flow_style=None, sort_keys=False, width=100)
    old = yaml.safe_load(path.read_text(encoding="utf-8")) if path.exists() else None
    if old == yaml.safe_load(body):
        return path
    if old is not None and (path.parent / name).exists():
        raise ConfigError(
            f"{path} holds another experiment {name!r}; give a new --experiment-name, or rerun "
            f"that one with: rllib train file {shlex.quote(str(path))}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# Expect: not measured; written by `{command}`.\n"
        f"# Rerun: rllib train file {shlex.quote(str(path))} (or abmapper train the same file).\n"
    )
    path.write_text(header + body, encoding="utf-8")
    return path


def cmd_train(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """`rllib train file F`, `rllib train -f F` and `rllib train --algo A [--env E] ...`."""
    words = list(args.words)
    if words[:1] == ["file"]:
        words = words[1:]
        if len(words) != 1:
            raise ConfigError("train file: expected one tuned YAML: rllib train file FILE.yaml")
    if len(words) > 1:
        raise ConfigError(f"train: unexpected arguments {words}; forms: " + _TRAIN_FORMS)
    file = words[0] if words else None
    if file and args.config_file:
        raise ConfigError(f"train: both a file ({file}) and -f {args.config_file}; give one")
    file = file or args.config_file
    if args.type == "python":
        raise ConfigError(
            "--type python: not kept: a tuned example here is data (YAML or JSON), never code"
        )
    if args.framework in _FRAMEWORKS_GONE:
        raise ConfigError(
            f"--framework: {args.framework!r} is gone from RLlib 2.60's new API stack; "
            "allowed: torch"
        )
    flags = {
        "--algo": args.algo,
        "--env": args.env,
        "--config": args.config,
        "--stop": args.stop,
        "--experiment-name": args.experiment_name,
        "--checkpoint-freq": args.checkpoint_freq,
        "--checkpoint-at-end": args.checkpoint_at_end or None,
        "--keep-checkpoints-num": args.keep_checkpoints_num,
        "--checkpoint-score-attr": args.checkpoint_score_attr,
    }
    forward = list(getattr(args, "forward", []))
    if file:
        given = [flag for flag, value in flags.items() if value is not None]
        if given:
            raise ConfigError(
                f"{given[0]}: with a tuned YAML the file says it (the old CLI ignored it with "
                "-f); edit the file, or use --stop-iters / --stop-timesteps / --num-env-runners"
            )
        return cli.main(["train", file, *forward])
    if not args.algo:
        raise ConfigError("train: give a tuned YAML or an algorithm; forms: " + _TRAIN_FORMS)
    storage = _forwarded_value(forward, "--storage-path", _default_storage())
    path = write_experiment_yaml(experiment_from_flags(args), storage, shlex.join(["rllib", *argv]))
    rerun = shlex.join(["rllib", "train", "file", str(path), *forward])
    print(f"abmapper: wrote {path}; rerun it with: {rerun}", file=sys.stderr)
    return cli.main(["train", str(path), *forward])


def _default_storage() -> str:
    for action in _abmapper_subparser("train")._actions:
        if "--storage-path" in action.option_strings:
            return str(action.default)
    return "~/ray_results"


_TRAIN_FORMS = (
    "`rllib train file FILE.yaml`, `rllib train -f FILE.yaml`, "
    "`rllib train --algo ALGO --env ENV [--config JSON] [--stop JSON]`"
)


# --------------------------------------------------------------------------- evaluate


def _newest_module_dir(root: Path) -> Path | None:
    direct = root / "learner_group" / "learner" / "rl_module"
    if direct.is_dir():
        return direct
    found = sorted(
        root.glob("**/learner_group/learner/rl_module"),
        key=lambda p: (p.stat().st_mtime, str(p)),
    )
    return found[-1] if found else None


def training_env_config(checkpoint: str) -> tuple[dict[str, Any], Path] | None:
    """The `env_config` a checkpoint of `abmapper train` was trained on, from Tune's JSON.

    Tune writes each trial's config to `TRIAL/params.json` (JSON: reading it runs no code); a
    checkpoint (`TRIAL/checkpoint_*`), a trial or an experiment folder is looked up the way
    `abmapper evaluate` picks its module (the newest).

    Returns:
        `(env_config, params.json path)`, or None outside a Tune trial folder.

    Raises:
        ConfigError: the path does not exist, or holds RLModules but not this package's
            `team` module (a checkpoint of a stock algorithm).
    """
    root = Path(checkpoint).expanduser()
    if not root.exists():
        raise ConfigError(f"checkpoint: {root} does not exist")
    modules = _newest_module_dir(root)
    if modules is None:
        return None  # `abmapper evaluate` says what is missing
    if not (modules / MODULE_ID).is_dir():
        held = sorted(p.name for p in modules.iterdir() if p.is_dir())
        raise ConfigError(
            f"checkpoint: {modules.parents[2]} holds RLModule(s) {', '.join(held) or 'none'}, "
            f"not this package's {MODULE_ID!r} policy; rllib evaluate runs checkpoints of "
            f"{', '.join(ALGORITHM_NAMES)}; restore others in Python with "
            "Algorithm.from_checkpoint(path) and call algo.evaluate()"
        )
    checkpoint_dir = modules.resolve().parents[2]
    for folder in (checkpoint_dir, checkpoint_dir.parent):  # Tune: TRIAL/checkpoint_000001
        params = folder / "params.json"
        if params.is_file():
            env_config = json.loads(params.read_text(encoding="utf-8")).get("env_config") or {}
            return dict(env_config), params
    return None


def _env_args(env_config: dict[str, Any]) -> list[str]:
    """`--scenario S --set key=value ...` of an env_config (values written as flow YAML)."""
    out: list[str] = []
    for key, value in env_config.items():
        if key == "scenario":
            out += ["--scenario", str(value)]
        else:
            text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
            text = text.removesuffix("\n...").removesuffix("...").strip()
            out += ["--set", f"{key}={text}"]
    return out


def cmd_evaluate(args: argparse.Namespace) -> int:
    """`rllib evaluate CHECKPOINT [--config JSON] [--episodes N] [--out FILE] ...`."""
    if args.algo is not None and args.algo not in ALGORITHM_NAMES:
        raise ConfigError(
            f"--algo: {args.algo!r}: rllib evaluate runs checkpoints of this package's "
            f"algorithms ({', '.join(ALGORITHM_NAMES)}); restore others in Python with "
            "Algorithm.from_checkpoint(path) and call algo.evaluate()"
        )
    config = parse_mapping(args.config, "--config") if args.config else {}
    extra = sorted(set(config) - {"env_config", "env"})
    if extra:
        raise ConfigError(
            f"--config: evaluation reads only env_config (and env); got {', '.join(extra)}"
        )
    for flag, env in (("--env", args.env), ("--config env", config.get("env"))):
        if env is not None and env != ENV_NAMES["team"]:
            raise ConfigError(
                f"{flag}: {env!r}: evaluation steps the world with the team policy; allowed: "
                f"{ENV_NAMES['team']} (pick the scenario with --config or --scenario)"
            )
    overrides = config.get("env_config") or {}
    if not isinstance(overrides, dict):
        raise ConfigError(f"--config env_config: expected a mapping, got {overrides!r}")
    base = training_env_config(args.checkpoint)
    env_config: dict[str, Any] = dict(base[0]) if base else {}
    if base:
        print(
            f"abmapper: the env_config the checkpoint was trained on ({base[1]}); --config, "
            "--scenario and --set override it",
            file=sys.stderr,
        )
    env_config.update(overrides)
    forward = list(getattr(args, "forward", []))
    # Absolute: RLlib 2.60 reads a relative checkpoint path as a URI without a scheme.
    checkpoint = str(Path(args.checkpoint).expanduser().resolve())
    return cli.main(["evaluate", checkpoint, *_env_args(env_config), *forward])


# --------------------------------------------------------------------------- parser, main


def other_rllib_scripts() -> list[str]:
    """Other installed packages that declare an `rllib` console script, as `name (target)`."""
    found = []
    for ep in metadata.entry_points(group="console_scripts", name="rllib"):
        name = getattr(getattr(ep, "dist", None), "name", None) or "?"
        if name.replace("-", "_").lower() != "rllib_abmapper":
            found.append(f"{name} ({ep.value})")
    return found


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `rllib`."""
    parser = argparse.ArgumentParser(
        prog="rllib",
        description="The old RLlib CLI's commands for rllib_abmapper, run by `abmapper train` / "
        "`abmapper evaluate` (same checks, progress lines and exit codes). Not Ray's own CLI: "
        "Ray 2.60 ships none.",
        epilog="`python -m rllib_abmapper.rllib_cli` runs the same when another `rllib` comes "
        "first on PATH.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    fmt = argparse.RawDescriptionHelpFormatter

    tr = sub.add_parser(
        "train",
        help="train from a tuned YAML, or from --algo/--env/--config/--stop",
        formatter_class=fmt,
        usage="rllib train file FILE.yaml [options]\n"
        "       rllib train -f FILE.yaml [options]\n"
        "       rllib train --algo ALGO [--env ENV] [--config JSON] [--stop JSON] [options]",
        description="Kept from the old RLlib CLI: `file FILE` and -f (a tuned YAML),\n"
        "--algo/--run/-a/-r (this package's algorithms or any that RLlib registers),\n"
        "--env/-e, --config/-c, --stop/-s, --experiment-name/-n, the checkpoint options,\n"
        "--num-samples, --resume, --local-dir (= --storage-path), --ray-address,\n"
        "--ray-num-cpus, --framework torch.\n\n"
        "--algo builds the experiment as a tuned YAML, checks it as `abmapper train` checks\n"
        "a file, writes it to STORAGE_PATH/NAME.yaml (to rerun or edit) and trains it.\n"
        "Checkpoints: every 10 iterations and at the end unless set (the old CLI wrote none).\n"
        "A tuned YAML says run, env, config, stop and checkpoints itself: those flags are\n"
        "refused with one (the old CLI ignored them with -f).",
        epilog=_not_kept_text(TRAIN_NOT_KEPT),
    )
    tr.add_argument("words", nargs="*", metavar="file FILE", help="the tuned YAML to run")
    tr.add_argument("-f", "--config-file", metavar="FILE", help="the tuned YAML to run")
    tr.add_argument(
        "-t", "--type", choices=["yaml", "json", "python"], help="file type (JSON is read as YAML)"
    )
    tr.add_argument(
        "-a", "-r", "--algo", "--run", dest="algo", help="a Tune-registered algorithm: PPO, ..."
    )
    tr.add_argument("-e", "--env", help="a Tune-registered env or a gymnasium id")
    tr.add_argument(
        "-c", "--config", metavar="JSON", help="AlgorithmConfig fields, JSON/YAML or a file"
    )
    tr.add_argument("-s", "--stop", metavar="JSON", help='e.g. {"training_iteration": 30}')
    tr.add_argument(
        "-n",
        "--experiment-name",
        metavar="NAME",
        help="results go to STORAGE_PATH/NAME (default ALGO-ENV; the old CLI's was 'default')",
    )
    tr.add_argument("--framework", choices=["torch", *_FRAMEWORKS_GONE], help="torch only")
    tr.add_argument("--checkpoint-freq", type=int, metavar="N", help="every N iterations")
    tr.add_argument("--checkpoint-at-end", action="store_true", help="checkpoint at the end")
    tr.add_argument("--keep-checkpoints-num", type=int, metavar="N", help="keep N checkpoints")
    tr.add_argument(
        "--checkpoint-score-attr", metavar="KEY", help="result key ranking the checkpoints kept"
    )
    tr.add_argument(
        "--local-dir",
        action=_Forward,
        forward_as="--storage-path",
        metavar="DIR",
        help="= --storage-path",
    )
    tr.add_argument(
        "--ray-address", action=_Forward, forward_as="--address", metavar="ADDR", help="= --address"
    )
    tr.add_argument(
        "--ray-num-cpus", action=_Forward, forward_as="--num-cpus", metavar="N", help="= --num-cpus"
    )
    _add_forwarded(tr, "train")
    _add_not_kept(tr, TRAIN_NOT_KEPT)

    ev = sub.add_parser(
        "evaluate",
        help="evaluate a checkpoint of this package's algorithms",
        formatter_class=fmt,
        description="Kept from the old RLlib CLI: CHECKPOINT (a checkpoint, trial or\n"
        "experiment folder of `abmapper train`), --algo/--run (checked: this package's\n"
        "algorithms), --env (abmapper_team), --config (its env_config), --episodes, --out\n"
        "(here a JSON summary with per-episode metrics).\n\n"
        "The env_config the checkpoint was trained on (Tune's params.json beside it) is\n"
        "the default; --config's env_config, then --scenario / --set override it.\n"
        "Checkpoints of stock RLlib algorithms are refused: restore them in Python with\n"
        "Algorithm.from_checkpoint(path) (README: In RLlib).",
        epilog=_not_kept_text(EVALUATE_NOT_KEPT),
    )
    ev.add_argument("checkpoint", help="checkpoint, trial or experiment folder")
    ev.add_argument("-a", "-r", "--algo", "--run", dest="algo", help="checked, not needed")
    ev.add_argument("-e", "--env", help=f"only {ENV_NAMES['team']}")
    ev.add_argument("-c", "--config", metavar="JSON", help='{"env_config": {...}}, JSON or YAML')
    ev.add_argument("--out", action=_Forward, forward_as="--json", metavar="FILE", help="= --json")
    _add_forwarded(ev, "evaluate", skip=("checkpoint", "policy"))
    _add_not_kept(ev, EVALUATE_NOT_KEPT)

    ex = sub.add_parser("example", help="list, print or run the shipped tuned YAMLs")
    exsub = ex.add_subparsers(dest="example_command", required=True)
    ls = exsub.add_parser("list", help="list the example ids")
    ls.add_argument("-f", "--filter", help="only ids containing this (case-insensitive)")
    get = exsub.add_parser("get", help="print an example's YAML")
    get.add_argument("example_id", metavar="ID")
    run = exsub.add_parser(
        "run",
        help="train an example (= rllib train file <its YAML>)",
        description="Trains the example's YAML with `abmapper train`; its options pass on.",
    )
    run.add_argument("example_id", metavar="ID")
    _add_forwarded(run, "train")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `rllib` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def command() -> int:
        others = other_rllib_scripts()
        if others:
            # pip writes console scripts without checking names: say whose `rllib` this is.
            print(
                f"abmapper: note: this `rllib` is rllib_abmapper's; {'; '.join(others)} also "
                "declares one (pip keeps the one installed last)",
                file=sys.stderr,
            )
        args = build_parser().parse_args(argv)
        if args.command == "train":
            return cmd_train(args, argv)
        if args.command == "evaluate":
            return cmd_evaluate(args)
        return cmd_example(args)

    # `rllib example list | head`: the same one-line errors and quiet closed pipe as `abmapper`.
    return cli.run_command(command)


if __name__ == "__main__":
    sys.exit(main())
