"""train -> checkpoint -> resume -> evaluate through the real `abmapper` command line."""

import subprocess
import sys
from pathlib import Path

import pytest

from rllib_abmapper.registration import ALGORITHM_NAMES
from rllib_abmapper.tuned_yaml import check_trials, load_experiments

ROOT = Path(__file__).resolve().parents[2]
TUNED = sorted((ROOT / "tuned_examples").rglob("*.yaml"))


def abmapper(*args, timeout=400):
    return subprocess.run(
        [sys.executable, "-m", "rllib_abmapper.cli", *map(str, args)],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


@pytest.mark.parametrize("path", TUNED, ids=[f"{p.parent.name}/{p.name}" for p in TUNED])
def test_every_tuned_yaml_loads_and_validates(path):
    experiments = load_experiments(path)
    assert experiments
    for exp in experiments:
        assert exp.run in ALGORITHM_NAMES
        check_trials(exp, num_cpus=2)
        first = path.read_text().splitlines()[0]
        assert first.startswith("# Expect"), "each tuned YAML opens with what it reaches"


@pytest.mark.slow
def test_train_resume_evaluate_roundtrip(tmp_path):
    yaml_path = ROOT / "tuned_examples" / "abmapper" / "debug_tiny.yaml"
    first = abmapper(
        "train", yaml_path, "--stop-iters", 1, "--storage-path", tmp_path, "--num-cpus", 2
    )
    assert first.returncode == 0, first.stderr[-3000:]
    assert "iter 1 " in first.stdout
    experiment = tmp_path / "abmapper-debug-tiny"
    assert list(experiment.glob("*/checkpoint_000000"))

    resumed = abmapper(
        "train",
        yaml_path,
        "--resume",
        "--stop-iters",
        2,
        "--storage-path",
        tmp_path,
        "--num-cpus",
        2,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "iter 2 " in resumed.stdout and "iter 1 " not in resumed.stdout  # continued

    for mode in ("--greedy", "--sample"):
        ev = abmapper("evaluate", experiment, "--scenario", "tiny", "--episodes", 3, mode)
        assert ev.returncode == 0, ev.stderr[-3000:]
        assert "success_rate" in ev.stdout and "checkpoint" in ev.stdout

    # Another team size (crowded I's 35 robots) runs; another view is refused in one line.
    other = abmapper("evaluate", experiment, "--scenario", "crowded_1", "--episodes", 1)
    assert other.returncode == 0 and "success_rate" in other.stdout, other.stderr[-3000:]
    wrong = abmapper("evaluate", experiment, "--set", "obs_radius=5", "--episodes", 1)
    assert wrong.returncode == 2
    assert "trained on observations of shape" in wrong.stderr
