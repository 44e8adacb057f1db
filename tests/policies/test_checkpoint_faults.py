"""Checkpoints as users pass them: relative paths, damaged and foreign checkpoints, folders.

Every fault is a real copy of a real checkpoint (one iteration of ABMapper on `tiny`, one of
stock PPO), damaged the way a killed or full-disk write leaves it. `evaluate`, `render` and
`export` must give one line naming the file and what is wrong, or fall back to the newest
complete checkpoint of a trial folder and say so.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import ray
import torch
from cli_helpers import assert_one_line, run

import rllib_abmapper
from rllib_abmapper import cli
from rllib_abmapper.algorithms.abmapper import ABMapperConfig

MODULE = Path("learner_group", "learner", "rl_module", "team")
TINY = ["--scenario", "tiny", "--episodes", "1"]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """`{"abmapper": path, "ppo": path}`: one-iteration checkpoints, written by `algo.save()`."""
    from ray.rllib.algorithms.ppo import PPOConfig

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ckpts")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    abmapper = (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=4)
        .training(train_batch_size_per_learner=256, minibatch_size=128, num_epochs=1)
        .debugging(seed=1)
    )
    # Stock PPO with its policy named like ours: a `team` module of another algorithm.
    ppo = (
        PPOConfig()
        .environment(
            "abmapper_per_agent", env_config={"scenario": "tiny", "flatten_observations": True}
        )
        .multi_agent(policies={"team"}, policy_mapping_fn=lambda *a, **k: "team")
        .env_runners(num_env_runners=0)
        .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
    )
    paths = {}
    try:
        for name, config in (("abmapper", abmapper), ("ppo", ppo)):
            algo = config.build_algo()
            try:
                algo.train()
                paths[name] = Path(algo.save(str(root / name)).checkpoint.path)
            finally:
                algo.stop()
    finally:
        ray.shutdown()
    return paths


def copy_of(checkpoints, tmp_path, name="abmapper", to="ckpt"):
    out = tmp_path / to
    shutil.copytree(checkpoints[name], out)
    return out


# -- relative paths -------------------------------------------------------------------------------


@pytest.mark.slow
def test_relative_paths_work_in_evaluate_render_and_export(
    checkpoints, tmp_path, monkeypatch, capsys
):
    # The README's commands use relative paths; pyarrow used to reject them (empty URI scheme).
    copy_of(checkpoints, tmp_path, to="results/exp/trial_0/checkpoint_000000")
    monkeypatch.chdir(tmp_path)
    for path in ("results/exp", "results/exp/trial_0/checkpoint_000000", "./results/exp/trial_0"):
        code, out, err = run(["evaluate", path, *TINY], capsys)
        assert code == 0 and "success_rate" in out, err
    code, out, err = run(["render", "results/exp", "--scenario", "tiny", "--out", "a.gif"], capsys)
    assert code == 0 and (tmp_path / "a.gif").stat().st_size > 0, err
    code, out, err = run(["export", "results/exp", "policy.pt"], capsys)
    assert code == 0 and "0 greedy actions differ" in out, err
    assert (tmp_path / "policy.pt").is_file()


@pytest.mark.slow
def test_console_script_with_a_relative_path_prints_no_traceback_or_deprecation(
    checkpoints, tmp_path
):
    # A fresh process: RLlib logs its `RLModule(config=...)` warning once per process, so only a
    # new one shows whether `evaluate` still prints it.
    copy_of(checkpoints, tmp_path)
    script = Path(sys.executable).with_name("abmapper")
    done = subprocess.run(
        [str(script), "evaluate", "ckpt", *TINY],
        check=False,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONWARNINGS": "default"},
    )
    assert done.returncode == 0, done.stderr
    assert "success_rate" in done.stdout
    assert "Traceback" not in done.stderr and "Deprecat" not in done.stderr, done.stderr


# -- damaged and foreign checkpoints ---------------------------------------------------------------


def truncate(file, keep=0.5):
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * keep)])


def rename_in(file, old, new):
    """Replaces the first `old` in a pickle by `new` padded to its length (the pickle stays valid:
    only what it names changes)."""
    data = file.read_bytes()
    assert old in data
    file.write_bytes(data.replace(old, new.ljust(len(old), b"_"), 1))


def damage(kind, ckpt, checkpoints=None):
    """Damages the checkpoint copy `ckpt`; returns (path to pass, parts of the expected line)."""
    module = ckpt / MODULE
    state, ctor = module / "module_state.pkl", module / "class_and_ctor_args.pkl"
    if kind == "truncated state":
        truncate(state)
        return ckpt, ["module_state.pkl", "truncated"]
    if kind == "truncated class":
        truncate(ctor, keep=0.9)
        return ckpt, ["class_and_ctor_args.pkl", "truncated"]
    if kind == "half-written (last bytes missing)":
        truncate(state, keep=0.999)
        return ckpt, ["module_state.pkl", "truncated"]
    if kind == "empty state file":
        state.write_bytes(b"")
        return ckpt, ["module_state.pkl", "empty"]
    if kind == "missing state file":
        state.unlink()
        return ckpt, ["module_state.pkl", "is missing"]
    if kind == "missing class file":
        ctor.unlink()
        return ckpt, ["class_and_ctor_args.pkl", "is missing"]
    if kind == "bytes after the end":
        with state.open("ab") as f:
            f.write(b"\x00" * 100)
        return ckpt, ["module_state.pkl", "100 bytes after the end"]
    if kind == "not a pickle":
        state.write_bytes(b"<html>404 Not Found</html>\n")
        return ckpt, ["module_state.pkl", "damaged"]
    if kind == "state file is a folder":
        state.unlink()
        state.mkdir()
        return ckpt, ["module_state.pkl", "is not a file"]
    if kind == "state of another checkpoint":  # PPO's weights beside ABMapper's class
        shutil.copy(checkpoints["ppo"] / MODULE / "module_state.pkl", state)
        return ckpt, ["module_state.pkl", "lacks 38 of the 38 weights", "two checkpoints"]
    if kind == "class of a package not installed":
        rename_in(ctor, b"rllib_abmapper.algorithms.abmapper.abmapper_rl_module", b"no_such_pkg")
        return ckpt, ["class_and_ctor_args.pkl", "package 'no_such_pkg", "not installed"]
    if kind == "class this version lacks":
        rename_in(ctor, b"ABMapperTorchRLModule", b"ABMapperTorchRLModulX")
        return ckpt, ["ABMapperTorchRLModulX", "the installed 'rllib_abmapper' does not have"]
    if kind == "a file instead of a folder":
        return state, ["module_state.pkl", "is a file"]
    if kind == "missing path":
        return ckpt.parent / "no_such_checkpoint", ["no_such_checkpoint", "does not exist"]
    if kind == "empty folder":
        shutil.rmtree(ckpt)
        ckpt.mkdir()
        return ckpt, [str(ckpt), "empty folder"]
    if kind == "a folder without checkpoints":
        shutil.rmtree(ckpt)
        ckpt.mkdir()
        (ckpt / "notes.txt").write_text("not a checkpoint")
        return ckpt, [str(ckpt), "no RLModule 'team'"]
    raise AssertionError(kind)


FAULTS = [
    "truncated state",
    "truncated class",
    "half-written (last bytes missing)",
    "empty state file",
    "missing state file",
    "missing class file",
    "bytes after the end",
    "not a pickle",
    "state file is a folder",
    "state of another checkpoint",
    "class of a package not installed",
    "class this version lacks",
    "a file instead of a folder",
    "missing path",
    "empty folder",
    "a folder without checkpoints",
]


@pytest.mark.slow
@pytest.mark.parametrize("kind", FAULTS)
def test_damaged_checkpoint_gives_one_line_naming_the_file(checkpoints, tmp_path, capsys, kind):
    path, parts = damage(kind, copy_of(checkpoints, tmp_path), checkpoints)
    for command in (["evaluate", str(path), *TINY], ["export", str(path), str(tmp_path / "p.pt")]):
        code, out, err = run(command, capsys)
        assert code == 2 and out == "", (command, out)
        assert_one_line(err, "checkpoint", *parts)
    assert not (tmp_path / "p.pt").exists()


@pytest.mark.slow
def test_render_refuses_a_damaged_checkpoint_before_writing(checkpoints, tmp_path, capsys):
    path, parts = damage("truncated state", copy_of(checkpoints, tmp_path))
    gif = tmp_path / "episode.gif"
    code, _, err = run(["render", str(path), "--scenario", "tiny", "--out", str(gif)], capsys)
    assert code == 2 and not gif.exists()
    assert_one_line(err, *parts)


@pytest.mark.slow
def test_stock_ppo_checkpoints_are_named_as_foreign(checkpoints, tmp_path, capsys):
    # PPO's module under our module id: loaded, then refused by what it is.
    ppo = copy_of(checkpoints, tmp_path, "ppo")
    code, _, err = run(["evaluate", str(ppo), *TINY], capsys)
    assert code == 2
    assert_one_line(err, str(ppo / MODULE), "PPO", "not an ABMapper or Mapper module")
    # The same module under PPO's default id: refused before anything is unpickled.
    renamed = copy_of(checkpoints, tmp_path, "ppo", to="ppo_default")
    (renamed / MODULE).rename(renamed / MODULE.parent / "default_policy")
    code, _, err = run(["export", str(renamed), str(tmp_path / "p.onnx")], capsys)
    assert code == 2
    assert_one_line(err, str(renamed), "'default_policy', not 'team'")


@pytest.mark.slow
def test_checkpoint_of_another_view_names_both_shapes(checkpoints, tmp_path, capsys):
    # Another team size runs (tests/test_team_sizes.py); another window cannot.
    argv = ["evaluate", str(checkpoints["abmapper"]), "--scenario", "crowded_1"]
    code, out, err = run([*argv, "--set", "obs_radius=5"], capsys)
    assert code == 2 and "success_rate" not in out
    assert_one_line(err, "(5, 15, 15) per agent", "this scenario gives (5, 11, 11)", "obs_radius")


# -- trial and experiment folders --------------------------------------------------------------------


def trial_with_two_checkpoints(checkpoints, tmp_path):
    """`exp/trial_0/checkpoint_00000{0,1}`, the second one written later."""
    trial = tmp_path / "exp" / "trial_0"
    old = copy_of(checkpoints, tmp_path, to="exp/trial_0/checkpoint_000000")
    new = copy_of(checkpoints, tmp_path, to="exp/trial_0/checkpoint_000001")
    later = (new / MODULE).stat().st_mtime + 60
    os.utime(new / MODULE, (later, later))
    return trial, old, new


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["truncated state", "missing class file", "empty state file"])
def test_trial_folder_falls_back_to_the_newest_complete_checkpoint(
    checkpoints, tmp_path, capsys, fault
):
    trial, old, new = trial_with_two_checkpoints(checkpoints, tmp_path)
    _, parts = damage(fault, new)
    for folder in (trial, trial.parent):
        code, out, err = run(["evaluate", str(folder), *TINY], capsys)
        assert code == 0 and "success_rate" in out, err
        assert_one_line(err, "skipped 1 newer incomplete", "checkpoint_000001", *parts)
        assert f"using the newest complete one, {old}" in err
    code, out, err = run(["export", str(trial), str(tmp_path / "p.pt")], capsys)
    assert code == 0 and f"from {old / MODULE}" in out


@pytest.mark.slow
def test_newest_complete_checkpoint_is_used_silently(checkpoints, tmp_path, capsys):
    trial, _, new = trial_with_two_checkpoints(checkpoints, tmp_path)
    code, out, err = run(["export", str(trial), str(tmp_path / "p.pt")], capsys)
    assert code == 0 and f"from {new / MODULE}" in out and err == ""


@pytest.mark.slow
def test_trial_folder_with_only_damaged_checkpoints_names_the_newest(checkpoints, tmp_path, capsys):
    trial, old, new = trial_with_two_checkpoints(checkpoints, tmp_path)
    damage("truncated state", old)
    damage("missing state file", new)
    code, _, err = run(["evaluate", str(trial), *TINY], capsys)
    assert code == 2
    assert_one_line(err, "none of the 2 checkpoints", "checkpoint_000001", "is missing")


@pytest.mark.slow
@pytest.mark.parametrize(
    "inside",
    ["learner_group", "learner_group/learner", "learner_group/learner/rl_module", str(MODULE)],
)
def test_a_folder_inside_a_checkpoint_is_read_as_its_checkpoint(
    checkpoints, tmp_path, capsys, inside
):
    # `export` prints the module folder it read; that path works as CHECKPOINT too.
    ckpt = copy_of(checkpoints, tmp_path)
    code, out, err = run(["export", str(ckpt / inside), str(tmp_path / "p.pt")], capsys)
    assert code == 0 and f"from {ckpt / MODULE}" in out, err


TUNED = """\
faults-tiny:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 2}
  checkpoint_config: {checkpoint_frequency: 1, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    train_batch_size_per_learner: 256
    minibatch_size: 128
    num_epochs: 1
"""


@pytest.mark.slow
def test_an_experiment_of_abmapper_train_falls_back_past_a_truncated_checkpoint(
    tmp_path, monkeypatch, capsys
):
    # The real layout Tune writes (experiment / trial / checkpoint_00000k), used as the README
    # does: relative paths from the folder the user trained in.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.yaml").write_text(TUNED)
    argv = ["train", "tiny.yaml", "--storage-path", "results", "--num-cpus", "2"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    found = sorted(Path("results/faults-tiny").glob(f"*/checkpoint_*/{MODULE}"))
    assert [p.parents[3].name for p in found] == ["checkpoint_000000", "checkpoint_000001"]
    code, out, err = run(["evaluate", "results/faults-tiny", *TINY], capsys)
    assert code == 0 and err == "" and "success_rate" in out
    truncate(found[-1] / "module_state.pkl")
    code, out, err = run(["evaluate", "results/faults-tiny", *TINY], capsys)
    assert code == 0 and "success_rate" in out, err
    assert_one_line(err, "checkpoint_000001", "module_state.pkl is truncated", "checkpoint_000000")
