"""`abmapper compare` end to end: a tiny sweep through Tune, its reports, resume, and bad input."""

import csv
import json

import pytest
import ray

from rllib_abmapper import comparison
from rllib_abmapper.cli import main

TINY = ["--envs", "tiny", "--seeds", "0", "--eval-episodes", "3", "--num-cpus", "2"]


def compare(out, *extra):
    return main(["compare", "--methods", "mapper", "abmapper", "--out", str(out), *TINY, *extra])


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    # One iteration of each method (1024 env steps in both tiny YAMLs).
    assert compare(out, "--budget", "1000") == 0
    return out


@pytest.mark.slow
def test_tiny_comparison_writes_table_curves_and_csv(tiny_sweep):
    table = (tiny_sweep / "table.md").read_text()
    assert "| env | Mapper | AB-Mapper |" in table
    assert "tiny" in table and "(n=1)" in table
    assert "Budget 1000 env steps" in table and "agent-steps/s" in table
    with open(tiny_sweep / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["method"] for r in rows) == ["abmapper", "mapper"]
    # The learner column: Mapper's YAML trains with its paper loss, AB-Mapper's with PPO.
    assert {r["method"]: r["loss"] for r in rows} == {"mapper": "actor_critic", "abmapper": "ppo"}
    for row in rows:
        assert float(row["env_steps"]) >= 1000  # trained to the budget
        assert 0.0 <= float(row["eval_success_rate"]) <= 1.0
        assert int(row["eval_episodes"]) == 3
        assert float(row["agent_steps_per_s"]) > 0
    png = (tiny_sweep / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    result = json.loads((tiny_sweep / "runs" / "mapper__tiny__seed0" / "result.json").read_text())
    assert result["curve"] and result["budget"] == 1000


@pytest.mark.slow
def test_rerun_skips_finished_runs(tiny_sweep, capsys):
    path = tiny_sweep / "runs" / "mapper__tiny__seed0" / "result.json"
    before = path.stat().st_mtime_ns
    assert compare(tiny_sweep, "--budget", "1000") == 0
    assert "2 already done, 0 to train" in capsys.readouterr().out
    assert path.stat().st_mtime_ns == before
    assert not ray.is_initialized()


@pytest.mark.slow
def test_other_budget_in_the_same_out_is_refused(tiny_sweep, capsys):
    assert compare(tiny_sweep, "--budget", "5000") == 2
    assert "budget 1000 env_steps" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flag", "value", "allowed"),
    [
        ("--methods", "mapper_lstm", "mapper, mapper_attention, mapper_bicnet, abmapper"),
        ("--envs", "crowded_4", "crowded_1, crowded_2, crowded_3, non_crowded, tiny"),
    ],
)
def test_bad_names_are_rejected_before_ray_starts(tmp_path, capsys, flag, value, allowed):
    argv = ["compare", "--budget", "10", "--out", str(tmp_path), flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert repr(value) in err and allowed in err
    assert not ray.is_initialized()
    assert not any(tmp_path.iterdir())  # nothing written


def test_plan_checks_budget_and_seeds(tmp_path):
    with pytest.raises(comparison.ConfigError, match="--budget"):
        comparison.plan_sweep(["mapper"], ["tiny"], [0], 0, tmp_path)
    with pytest.raises(comparison.ConfigError, match="--seeds"):
        comparison.plan_sweep(["mapper"], ["tiny"], ["x"], 10, tmp_path)
    sweep = comparison.plan_sweep(["mapper,abmapper"], ["tiny"], ["0,1"], 10, tmp_path)
    assert [r.run_id for r in sweep.runs] == [
        "mapper__tiny__seed0",
        "mapper__tiny__seed1",
        "abmapper__tiny__seed0",
        "abmapper__tiny__seed1",
    ]
    assert all(r.param_space["seed"] == r.seed for r in sweep.runs)


def test_config_overrides_reach_every_run_and_typos_are_rejected(tmp_path, capsys):
    overrides = {"model_config.mask_blocked_moves": "occupied", "env_config.rewards.progress": 0.5}
    sweep = comparison.plan_sweep(
        ["mapper", "abmapper"], ["tiny"], [0], 10, tmp_path, overrides=overrides
    )
    for run in sweep.runs:
        assert run.param_space["_model_config"]["mask_blocked_moves"] == "occupied"
        assert run.env_config["rewards"]["progress"] == 0.5
    assert "scale" in sweep.runs[0].env_config["rewards"]  # the YAML's other rewards are kept
    argv = ["compare", "--budget", "10", "--out", str(tmp_path), "--envs", "tiny"]
    assert main([*argv, "--config", "model_config.mask_blocked_move=occupied"]) == 2
    assert "mask_blocked_move" in capsys.readouterr().err
    assert main([*argv, "--config", "model_config.mask_blocked_moves=occupid"]) == 2
    assert "mask_blocked_moves" in capsys.readouterr().err
    assert main([*argv, "--config", "env_config.tasks=lifelong"]) == 2  # no success rates
    assert "env_config.tasks: compare ranks one-shot success rates" in capsys.readouterr().err
    # Trials are evaluated on one fixed setting: drawn settings would be ignored.
    assert main([*argv, "--config", "env_config.episode_sampling={num_agents: [2, 4]}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("abmapper: --config env_config.episode_sampling: compare evaluates")
    assert err.count("\n") == 0 and "--config env_config.num_agents=35" in err
    assert not ray.is_initialized()
