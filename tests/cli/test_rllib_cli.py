"""The `rllib` console script: the old RLlib CLI's forms, run through `abmapper train/evaluate`."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper import cli, rllib_cli
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml import load_experiments

ROOT = Path(__file__).resolve().parents[2]
TINY_YAML = ROOT / "tuned_examples" / "abmapper" / "debug_tiny.yaml"
RLLIB = Path(sys.executable).parent / "rllib"  # the console script of this environment


def rllib(*args, cwd, timeout=400):
    return subprocess.run(
        [str(RLLIB), *map(str, args)],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


def run_main(main, argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- examples


def test_example_list_shows_every_tuned_yaml_and_get_prints_it(capsys):
    shipped = {f"{p.parent.name}/{p.stem}" for p in (ROOT / "tuned_examples").rglob("*.yaml")}
    assert len(shipped) >= 20
    code, out, _ = run_main(rllib_cli.main, ["example", "list"], capsys)
    assert code == 0
    assert {line.split()[0] for line in out.splitlines()} == shipped

    code, out, _ = run_main(rllib_cli.main, ["example", "list", "--filter", "TINY"], capsys)
    assert {line.split()[0] for line in out.splitlines()} == {
        i
        for i in shipped
        if "debug_tiny" in i  # a substring filter
    }
    assert "ABMapper on abmapper_team/tiny: env_runners/success_rate >= 0.9" in out

    code, out, _ = run_main(rllib_cli.main, ["example", "get", "abmapper/debug_tiny"], capsys)
    assert code == 0 and out == TINY_YAML.read_text()


def test_tuned_yamls_ship_in_the_package():
    # The wheel takes the package-data globs; a YAML they miss would be absent from `pip install`.
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    package = ROOT / "rllib_abmapper"
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["rllib_abmapper"]
    shipped = {p for g in globs for p in package.glob(g) if p.suffix == ".yaml"}
    assert shipped == set((package / "tuned_examples").rglob("*.yaml"))
    # README, tests and benchmarks name tuned_examples/...: the root link reaches the same files.
    assert (ROOT / "tuned_examples").resolve() == rllib_cli.TUNED_DIR


# --------------------------------------------------------------------------- bad forms


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "file", "missing.yaml"],
        ["train", "-f", "missing.yaml"],
        ["train", "missing.yaml"],
    ],
    ids=["file", "-f", "bare"],
)
def test_missing_file_is_the_error_of_abmapper_train(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    expected = run_main(cli.main, ["train", "missing.yaml"], capsys)
    assert expected[0] == 2
    assert run_main(rllib_cli.main, argv, capsys) == expected


def test_unknown_algo_is_the_error_of_abmapper_train_on_the_same_yaml(tmp_path, capsys):
    argv = ["train", "--algo", "PPOO", "--env", "CartPole-v1", "--storage-path", str(tmp_path)]
    code, out, err = run_main(rllib_cli.main, argv, capsys)
    assert code == 2 and out == ""
    assert "run: unknown trainable 'PPOO'; did you mean 'PPO'?" in err
    assert not list(tmp_path.iterdir())  # checked before anything is written

    # The file `rllib train --algo` would have written, given to `abmapper train`.
    path = tmp_path / "ppoo-cartpole-v1.yaml"
    path.write_text(yaml.safe_dump({"ppoo-cartpole-v1": {"run": "PPOO", "env": "CartPole-v1"}}))
    assert run_main(cli.main, ["train", str(path)], capsys) == (2, "", err)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["train", "--algo", "PPO", "--stop", '{"training_iteration": 1'], "--stop: not valid"),
        (["train", "--algo", "PPO", "--config", "[1, 2]"], "--config: expected a JSON/YAML"),
        (["train", "--algo", "PPO", "--stop", '{"episode_reward_mean": 1}'], "episode_return"),
        (["train", "--algo", "PPO", "--env", "abmapper_team"], "no encoder for its Dict"),
        (["train", "file", "x.yaml", "--stop", "{}"], "--stop: with a tuned YAML"),
        (["train", "--algo", "PPO", "--framework", "tf2"], "allowed: torch"),
        (["train", "--algo", "PPO", "--ray-num-gpus", "1"], "--ray-num-gpus: an option of"),
        (["train", "--local-mode", "file", "x.yaml"], "--local-mode: an option of"),
        (["train", "--type", "python", "file", "x.py"], "never code"),
        (["train"], "give a tuned YAML or an algorithm"),
        (["evaluate", "ckpt", "--steps", "10"], "--steps: an option of"),
        (["evaluate", "ckpt", "--algo", "PPO"], "Algorithm.from_checkpoint"),
        (["evaluate", "missing"], "missing does not exist"),
        (["evaluate", "ckpt", "--config", '{"env": "CartPole-v1"}'], "allowed: abmapper_team"),
        (["evaluate", "ckpt", "--config", '{"env_config": [1]}'], "expected a mapping"),
        (["example", "get", "abmapper/crowded1"], "did you mean 'abmapper/crowded_1'"),
        (["example", "run", "nope"], "unknown id 'nope'"),
    ],
)
def test_bad_forms_fail_with_one_line_before_ray(argv, says, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(rllib_cli.main, argv, capsys)
    assert code == 2 and out == "", err
    assert err.startswith("abmapper: ") and err.count("\n") == 1, err
    assert says in err
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- inputs users type

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=8,
)


@given(st.dictionaries(st.text(max_size=10), json_values, max_size=4))
def test_any_json_mapping_reads_as_json(value):
    # PyYAML alone would read `1e-05` (what json.dumps writes) as a string.
    assert rllib_cli.parse_mapping(json.dumps(value), "--config") == value


@given(st.text(max_size=40))
def test_any_text_is_a_mapping_or_a_one_line_error(text):
    try:
        value = rllib_cli.parse_mapping(text, "--stop")
    except ConfigError as err:
        assert str(err).startswith("--stop") and "\n" not in str(err)
    else:
        assert isinstance(value, dict)


@settings(max_examples=25, deadline=None)
@given(
    lr=st.floats(1e-7, 1e-2),
    epochs=st.integers(1, 30),
    iters=st.integers(1, 10**6),
    freq=st.none() | st.integers(1, 50),
)
def test_the_yaml_of_train_algo_loads_back_as_the_same_experiment(lr, epochs, iters, freq):
    argv = ["train", "--algo", "PPO", "--env", "CartPole-v1"]
    argv += ["--config", json.dumps({"lr": lr, "num_epochs": epochs})]
    argv += ["--stop", json.dumps({"training_iteration": iters})]
    argv += ["--checkpoint-freq", str(freq)] if freq else []
    args = rllib_cli.build_parser().parse_args(argv)
    with tempfile.TemporaryDirectory() as storage:
        path = rllib_cli.write_experiment_yaml(
            rllib_cli.experiment_from_flags(args), storage, "rllib " + " ".join(argv)
        )
        assert path == Path(storage).resolve() / "ppo-cartpole-v1.yaml"
        (exp,) = load_experiments(path)
    assert (exp.run, exp.env, exp.stop) == ("PPO", "CartPole-v1", {"training_iteration": iters})
    assert exp.config == {"lr": lr, "num_epochs": epochs}
    assert exp.checkpoint_config["checkpoint_frequency"] == (freq or 10)


# --------------------------------------------------------------------------- real runs

RESTORE = """
import json, sys
from pathlib import Path
import torch
import rllib_abmapper
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.core.columns import Columns
from rllib_abmapper import TeamMAPFEnv

torch.set_num_threads(1)
checkpoint = max(Path(sys.argv[1]).resolve().glob("*/checkpoint_*"))
algo = Algorithm.from_checkpoint(str(checkpoint))
success = algo.evaluate()["env_runners"]["success_rate"]
module = algo.get_module("team")
env = TeamMAPFEnv(algo.config.env_config)
obs, _ = env.reset(seed=0)
batch = {k: torch.from_numpy(v)[None] for k, v in obs["team"].items()}
logits = module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
dist = module.get_inference_action_dist_cls().from_logits(logits)
actions = dist.to_deterministic().sample()[0].numpy()
_, rewards, *_ = env.step({"team": actions})
print(json.dumps({"iteration": algo.iteration, "success": float(success),
                  "logits": list(logits.shape), "actions": actions.tolist(),
                  "reward": float(rewards["team"])}))
algo.stop()
"""


@pytest.mark.slow
def test_file_forms_continue_one_run_then_evaluate_and_restore(tmp_path):
    common = ["--storage-path", "res", "--num-cpus", 2]
    # Three historical forms, each one more iteration of the same experiment.
    for i, form in enumerate(
        [
            ["train", "-f", TINY_YAML, "--stop-iters", 1],
            ["train", "file", TINY_YAML, "--resume", "--stop-iters", 2],
            ["example", "run", "abmapper/debug_tiny", "--resume", "--stop-iters", 3],
        ],
        start=1,
    ):
        done = rllib(*form, *common, cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-3000:]
        assert f"iter {i} " in done.stdout and f"iter {i - 1} " not in done.stdout
    experiment = tmp_path / "res" / "abmapper-debug-tiny"

    ev = rllib(
        "evaluate", "res/abmapper-debug-tiny", "--episodes", 3, "--out", "ev.json", cwd=tmp_path
    )
    assert ev.returncode == 0, ev.stderr[-3000:]
    assert "on tiny" in ev.stdout and "trained on" in ev.stderr and "params.json" in ev.stderr
    records = [json.loads(line) for line in (tmp_path / "ev.json").read_text().splitlines()]
    assert sum("episode" in r for r in records) == 3  # JSON lines: header, episodes, summary

    # RLlib's own restore of the checkpoint `abmapper train` wrote: evaluate, then one step.
    restored = subprocess.run(
        [sys.executable, "-c", RESTORE, str(experiment)],
        capture_output=True,
        text=True,
        timeout=400,
        cwd=tmp_path,
        check=False,
    )
    assert restored.returncode == 0, restored.stderr[-3000:]
    got = json.loads(restored.stdout.strip().splitlines()[-1])
    assert got["iteration"] == 3  # the last checkpoint of the continued run
    assert 0.0 <= got["success"] <= 1.0
    assert got["logits"] == [1, 4 * 9]  # tiny: 4 robots x 9 actions
    assert len(got["actions"]) == 4 and all(0 <= a < 9 for a in got["actions"])


@pytest.mark.slow
def test_algo_form_writes_a_tuned_yaml_that_trains(tmp_path):
    config = {
        "env_config": {"scenario": "tiny"},
        "num_env_runners": 0,
        "train_batch_size_per_learner": 256,
        "minibatch_size": 64,
        "num_epochs": 1,
    }
    done = rllib(
        "train", "--algo", "PPO", "--env", "abmapper_per_agent", "--config", json.dumps(config),
        "--stop", '{"training_iteration": 1}', "--storage-path", "res", "--num-cpus", 2,
        cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "iter 1 " in done.stdout
    written = tmp_path / "res" / "ppo-abmapper_per_agent.yaml"
    assert f"rerun it with: rllib train file {written}" in done.stderr
    (exp,) = load_experiments(written)
    assert exp.config["env_config"] == {"scenario": "tiny", "flatten_observations": True}
    assert exp.config["policies"] == ["shared"]
    assert list((tmp_path / "res" / "ppo-abmapper_per_agent").glob("*/checkpoint_000000"))

    # A stock PPO checkpoint is refused in one line, naming the module it holds.
    ev = rllib("evaluate", "res/ppo-abmapper_per_agent", cwd=tmp_path)
    assert ev.returncode == 2
    assert ev.stderr.count("\n") == 1 and "holds RLModule(s) shared" in ev.stderr


def test_another_packages_rllib_script_is_named_on_every_run(tmp_path, capsys, monkeypatch):
    # pip overwrites a console script of the same name silently; the survivor says whose it is.
    info = tmp_path / "oldray_cli-2.40.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: oldray-cli\nVersion: 2.40.0\n")
    (info / "entry_points.txt").write_text("[console_scripts]\nrllib = ray.rllib.scripts:cli\n")
    code, _, err = run_main(rllib_cli.main, ["example", "list"], capsys)
    assert code == 0 and "note" not in err
    monkeypatch.syspath_prepend(str(tmp_path))
    code, out, err = run_main(rllib_cli.main, ["example", "list"], capsys)
    assert code == 0 and "abmapper/debug_tiny" in out
    assert err == (
        "abmapper: note: this `rllib` is rllib_abmapper's; oldray-cli (ray.rllib.scripts:cli) "
        "also declares one (pip keeps the one installed last)\n"
    )


def test_the_yaml_of_a_run_is_never_replaced_by_another_experiment(tmp_path):
    def write(lr):
        config = {"lr": lr}
        data = {"ppo-cartpole-v1": {"run": "PPO", "env": "CartPole-v1", "config": config}}
        return rllib_cli.write_experiment_yaml(data, str(tmp_path), "rllib train ...")

    path = write(0.001)
    assert write(0.01) == path and "lr: 0.01" in path.read_text()  # no run used the first yet
    (tmp_path / "ppo-cartpole-v1").mkdir()  # a run of it exists now
    first = path.read_text()
    assert write(0.01) == path and path.read_text() == first  # the same run: --resume
    with pytest.raises(ConfigError, match="holds another experiment 'ppo-cartpole-v1'"):
        write(0.001)
    assert path.read_text() == first


@given(
    st.dictionaries(
        st.text("abcdefghij_", min_size=1, max_size=8).filter(lambda k: k != "scenario"),
        json_values,
        max_size=4,
    )
)
def test_a_training_env_config_reaches_abmapper_evaluate_unchanged(env_config):
    # `abmapper evaluate --set KEY=VALUE` reads VALUE as YAML (README: Evaluate and render).
    args = rllib_cli._env_args({"scenario": "tiny", **env_config})
    assert args[:2] == ["--scenario", "tiny"]
    pairs = [item.partition("=") for item in args[3::2]]
    assert args[2::2] == ["--set"] * len(env_config)
    assert {k: yaml.safe_load(v) for k, _, v in pairs} == env_config
