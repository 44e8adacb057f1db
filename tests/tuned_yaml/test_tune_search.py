"""Tune searches from a tuned YAML: scheduler/searcher checks, and a real ASHA search."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import ray
import yaml
from ray.tune.schedulers import AsyncHyperBandScheduler
from ray.tune.search import BasicVariantGenerator

from rllib_abmapper.cli import main
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml import (
    check_trials,
    load_experiments,
    make_tune_config,
    parse_experiments,
    with_overrides,
)

ROOT = Path(__file__).resolve().parents[2]
SEARCH_YAML = ROOT / "tuned_examples" / "abmapper" / "search_crowded_1.yaml"


def tiny_search(tune_config: dict, num_samples: int = 3, iterations: int = 3) -> dict:
    """A search on the tiny scenario small enough for a test (about 1 s per trial iteration)."""
    return {
        "tiny-search": {
            "run": "ABMapper",
            "env": "abmapper_team",
            "stop": {"training_iteration": iterations},
            "num_samples": num_samples,
            "checkpoint_config": {"checkpoint_frequency": 0, "checkpoint_at_end": False},
            "tune_config": tune_config,
            "config": {
                "env_config": {"scenario": "tiny", "rewards": {"scale": 0.1}},
                "num_env_runners": 0,
                "num_envs_per_env_runner": 2,
                "train_batch_size_per_learner": 128,
                "minibatch_size": 64,
                "num_epochs": 1,
                "actor_lr": {"loguniform": [1.0e-4, 1.0e-3]},
                "model_config": {"rnn_hidden": {"choice": [8, 16]}},
            },
        }
    }


def error_of(tune_config: dict) -> str:
    with pytest.raises(ConfigError) as info:
        parse_experiments(tiny_search(tune_config), "s.yaml")
    return str(info.value)


@pytest.mark.parametrize(
    ("scheduler", "needles"),
    [
        (
            {"type": "asha", "grace_perod": 2},
            [
                "tune_config.scheduler: unknown scheduler 'asha' argument 'grace_perod'",
                "did you mean 'grace_period'?",
                "Allowed: brackets, grace_period, max_t, reduction_factor, stop_last_trials, time_attr",
            ],
        ),
        (
            {"type": "ashaa"},
            ["unknown scheduler type 'ashaa'; did you mean 'asha'?", "Allowed: ", "fifo"],
        ),
        ({"type": "asha", "reduction_factor": 1}, ["reduction_factor: expected a number > 1"]),
        ({"type": "asha", "max_t": 2, "grace_period": 5}, ["grace_period 5 exceeds max_t 2"]),
        ({"type": "asha", "metric": "x"}, ["scheduler.metric: set it once, as tune_config.metric"]),
        (
            {"type": "asha", "time_attr": "timesteps_total"},
            ["time_attr: 'timesteps_total' is an old API stack result key"],
        ),
        ({"grace_period": 2}, ["scheduler: expected {type: NAME, <arguments>}", "asha"]),
        ({"type": "fifo", "max_t": 3}, ["scheduler 'fifo' takes no arguments"]),
    ],
)
def test_bad_scheduler_is_rejected_naming_the_field(scheduler, needles):
    msg = error_of({"scheduler": scheduler})
    assert "s.yaml: experiment 'tiny-search': tune_config.scheduler" in msg
    for needle in needles:
        assert needle in msg


def test_bad_search_alg_names_the_allowed_types():
    msg = error_of({"search_alg": {"type": "optuna"}})
    assert "tune_config.search_alg: unknown search_alg type 'optuna'" in msg
    assert "Allowed: basic_variant, random, variant_generator" in msg
    msg = error_of({"search_alg": {"type": "random", "seed": 3}})
    assert "'seed'" in msg and "random_state" in msg


def test_bad_scheduler_fails_in_the_cli_before_ray_starts(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tiny_search({"scheduler": {"type": "asha", "maxt": 3}})))
    assert main(["train", str(path), "--storage-path", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown scheduler 'asha' argument 'maxt'; did you mean 'max_t'?" in err
    assert not ray.is_initialized()


def test_search_yaml_validates_and_searches_what_it_says():
    [exp] = load_experiments(SEARCH_YAML)
    check_trials(exp, num_cpus=2)
    config = exp.config
    assert "loguniform" in config["actor_lr"] and "loguniform" in config["critic_lr"]
    assert "choice" in config["model_config"]["z_neighbours"]
    assert "choice" in config["model_config"]["rnn_hidden"]
    assert config["env_config"]["scenario"] == "crowded_1"
    tune_config = make_tune_config(exp)
    assert isinstance(tune_config.scheduler, AsyncHyperBandScheduler)
    assert isinstance(tune_config.search_alg, BasicVariantGenerator)
    assert tune_config.metric == "env_runners/success_rate" and tune_config.mode == "max"
    assert tune_config.num_samples == exp.num_samples > 1
    assert tune_config.max_concurrent_trials == 2
    assert with_overrides(exp, num_samples=2).num_samples == 2


def test_scheduler_without_metric_uses_the_summary_metric():
    [exp] = parse_experiments(tiny_search({"scheduler": "asha"}))
    tune_config = make_tune_config(exp)
    assert tune_config.metric == "env_runners/episode_return_mean"
    assert tune_config.mode == "max"


def test_per_trial_resources_come_from_the_config():
    data = tiny_search({"max_concurrent_trials": 1})
    data["tiny-search"]["config"].update(
        num_env_runners=2, num_cpus_per_env_runner=0.5, num_cpus_for_main_process=2
    )
    [exp] = parse_experiments(data)
    assert check_trials(exp, num_cpus=4)["CPU"] == 3.0  # 2 for the trial, 2 x 0.5 for runners
    with pytest.raises(ConfigError, match="a trial needs 3 CPUs"):
        check_trials(exp, num_cpus=2)
    assert make_tune_config(exp).max_concurrent_trials == 1


def _printed_config(stdout: str) -> dict:
    """The YAML block under `config:` of the best-trial summary."""
    lines = stdout.splitlines()
    start = lines.index("  config:") + 1
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("    "))
    return yaml.safe_load(textwrap.dedent("\n".join(lines[start:end])))


@pytest.mark.slow
def test_tiny_asha_search_runs_end_to_end_and_prints_the_best_trial(tmp_path):
    path = tmp_path / "search.yaml"
    tune_config = {
        "metric": "env_runners/episode_return_mean",
        "mode": "max",
        "max_concurrent_trials": 2,
        "scheduler": {"type": "asha", "max_t": 3, "grace_period": 1, "reduction_factor": 2},
        "search_alg": {"type": "random", "random_state": 7},
    }
    path.write_text(yaml.safe_dump(tiny_search(tune_config)))
    run = subprocess.run(
        [sys.executable, "-m", "rllib_abmapper.cli", "train", str(path), "--num-cpus", "2",
         "--storage-path", str(tmp_path / "results")],
        check=False, capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    assert "== tiny-search: 3 trial(s), 0 errored" in out
    assert "best trial by env_runners/episode_return_mean (max)" in out
    assert "trials by env_runners/episode_return_mean (max), iterations reached of 3:" in out

    # Every trial Tune ran, with the values it drew and its last metric.
    trials = []
    for params in (tmp_path / "results" / "tiny-search").glob("*/params.json"):
        drawn = json.loads(params.read_text())
        last = json.loads(params.with_name("result.json").read_text().splitlines()[-1])
        trials.append((drawn, last))
    assert len(trials) == 3
    drawn_values = {(d["actor_lr"], d["_model_config"]["rnn_hidden"]) for d, _ in trials}
    assert len(drawn_values) == 3, "random search drew distinct configs"

    best = _printed_config(out)
    assert (best["actor_lr"], best["model_config"]["rnn_hidden"]) in drawn_values
    assert best["env_config"]["scenario"] == "tiny"
    returns = {
        (d["actor_lr"], d["_model_config"]["rnn_hidden"]): r["env_runners"]["episode_return_mean"]
        for d, r in trials
    }
    assert returns[best["actor_lr"], best["model_config"]["rnn_hidden"]] == max(returns.values())
    # ASHA may stop weaker trials at its rungs (1 and 2); none runs past max_t.
    iterations = [r["training_iteration"] for _, r in trials]
    assert max(iterations) == 3 and all(1 <= i <= 3 for i in iterations)
