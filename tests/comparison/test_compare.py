"""`abmapper compare` end to end: a tiny sweep through Tune, its reports, resume, and bad input."""

import csv
import json

import pytest
import ray

from rllib_abmapper import comparison
from rllib_abmapper.cli import main

TINY = ["--envs", "tiny", "--seeds", "0", "--num-cpus", "2"]
#: Two held-out maps x 3 episodes, greedy and sampled (the defaults are 5 maps x 100).
HELD_OUT = ["--eval-map-seeds", "100", "101", "--eval-episodes", "3"]


def compare(out, *extra):
    argv = ["compare", "--methods", "mapper", "abmapper", "--out", str(out), *TINY]
    return main([*argv, *(extra if "--eval-episodes" in extra else (*HELD_OUT, *extra))])


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    # One iteration of each method (1024 env steps in both tiny YAMLs).
    assert compare(out, "--budget", "1000") == 0
    return out


@pytest.mark.slow
def test_tiny_comparison_writes_table_curves_and_csv(tiny_sweep):
    table = (tiny_sweep / "table.md").read_text()
    for actions in ("greedy", "sampled"):
        assert f"## Held-out success, {actions} actions" in table
    assert table.count("| env | Mapper | AB-Mapper | LRA* | LRA* + yield |") == 2
    assert "tiny" in table and "(n=1)" in table and "map_seed 100 101" in table
    assert "Budget 1000 env steps" in table and "Training cost" in table
    with open(tiny_sweep / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    learned = [r for r in rows if r["learner"] != "classical"]
    assert sorted((r["method"], r["actions"]) for r in learned) == [
        ("abmapper", "greedy"),
        ("abmapper", "sampled"),
        ("mapper", "greedy"),
        ("mapper", "sampled"),
    ]
    # The loss column records what each tuned YAML trains with (both PPO since the searches).
    assert {r["method"]: (r["learner"], r["loss"]) for r in learned} == {
        "mapper": ("tuned", "ppo"),
        "abmapper": ("tuned", "ppo"),
    }
    for row in rows:
        assert 0.0 <= float(row["success"]) <= 1.0
        assert float(row["success_ci95"]) >= 0.0
        assert int(row["eval_episodes"]) == 6 and row["eval_maps"] == "100 101"
        assert float(row["wall_s"]) > 0
    for row in learned:
        assert float(row["env_steps"]) >= 1000  # trained to the budget
        assert float(row["episodes_trained"]) > 0
        assert float(row["agent_steps_per_s"]) > 0
    assert sorted(r["method"] for r in rows if r["learner"] == "classical") == [
        "lra_star",
        "lra_star_no_yield",
    ]
    png = (tiny_sweep / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    result = json.loads((tiny_sweep / "runs" / "mapper__tiny__seed0" / "result.json").read_text())
    assert result["curve"] and result["budget"] == 1000
    assert len(result["eval"]["greedy"]["episode_success"]) == 6


@pytest.mark.slow
def test_classical_rows_play_the_held_out_episodes_of_abmapper_evaluate(tiny_sweep):
    """The LRA* row is what `abmapper evaluate --policy lra_star --set map_seed=M` prints."""
    from rllib_abmapper.evaluation import evaluate
    from rllib_abmapper.policies.lra_star import LRAStarPolicy

    cached = json.loads((tiny_sweep / "classical" / "tiny.json").read_text())
    row = cached["rows"]["lra_star"]
    world = {"scenario": "tiny"}
    again = [
        e["success_rate"]
        for m in (100, 101)
        for e in evaluate({**world, "map_seed": m}, LRAStarPolicy(seed=50000), 3, 50000).episodes
    ]
    assert row["episode_success"] == again


@pytest.mark.slow
def test_rerun_skips_finished_runs(tiny_sweep, capsys):
    path = tiny_sweep / "runs" / "mapper__tiny__seed0" / "result.json"
    before = path.stat().st_mtime_ns
    assert compare(tiny_sweep, "--budget", "1000") == 0
    assert "2 already done, 0 to train, 0 trained to play again" in capsys.readouterr().out
    assert path.stat().st_mtime_ns == before
    assert not ray.is_initialized()


@pytest.mark.slow
def test_other_held_out_settings_play_again_without_training(tiny_sweep, tmp_path, capsys):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(tiny_sweep, out)
    train = out / "runs" / "mapper__tiny__seed0" / "train.json"
    before = train.stat().st_mtime_ns
    extra = ("--eval-map-seeds", "102", "--eval-episodes", "2", "--eval-actions", "greedy")
    assert compare(out, "--budget", "1000", *extra) == 0
    assert "0 to train, 2 trained to play again" in capsys.readouterr().out
    assert train.stat().st_mtime_ns == before  # not trained again
    result = json.loads(train.with_name("result.json").read_text())
    assert result["held_out"]["map_seeds"] == [102] and list(result["eval"]) == ["greedy"]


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


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--eval-actions", "best"], "--eval-actions: ['best']; allowed: one or both of greedy"),
        (["--eval-map-seeds", "0"], "--eval-map-seeds: 0 is the map"),
        (["--eval-map-seeds", "3", "3"], "--eval-map-seeds: give distinct integers"),
        (["--eval-episodes", "0"], "--eval-episodes: episodes per map, >= 1"),
        (["--learners", "sgd"], "--learners: unknown name 'sgd'; allowed: tuned, actor_critic"),
    ],
)
def test_bad_held_out_settings_are_one_line_errors(tmp_path, capsys, flags, message):
    argv = ["compare", "--budget", "10", "--out", str(tmp_path), "--envs", "tiny", *flags]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0
    assert not ray.is_initialized()
    assert not any(tmp_path.iterdir())


def test_learners_make_the_two_columns_of_the_table(tmp_path):
    sweep = comparison.plan_sweep(
        ["mapper", "abmapper"], ["tiny"], [0], 10, tmp_path, learners=["actor_critic", "ppo"]
    )
    assert [(r.run_id, r.param_space["loss"]) for r in sweep.runs] == [
        ("mapper-actor_critic__tiny__seed0", "actor_critic"),
        ("mapper-ppo__tiny__seed0", "ppo"),
        ("abmapper-actor_critic__tiny__seed0", "actor_critic"),
        ("abmapper-ppo__tiny__seed0", "ppo"),
    ]
    with pytest.raises(comparison.ConfigError, match="--config loss"):
        comparison.plan_sweep(
            ["mapper"], ["tiny"], [0], 10, tmp_path, learners=["ppo"], overrides={"loss": "ppo"}
        )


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


def test_report_pairs_each_claim_and_each_method_with_lra_star_over_the_same_episodes(tmp_path):
    """The claims table differences methods run by run (same seed, same episodes)."""
    held_out = comparison.HeldOut(map_seeds=(100,), episodes=4, actions=("greedy",))
    sweep = comparison.plan_sweep(None, ["tiny"], [0, 1], 10, tmp_path, held_out=held_out)
    success = {  # per method: the 4 episodes' success of seed 0 and of seed 1
        "mapper": ([0.0, 0.0, 0.5, 0.5], [0.0, 0.5, 0.5, 0.5]),
        "mapper_attention": ([0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 1.0]),
        "mapper_bicnet": ([1.0, 0.5, 0.5, 0.5], [0.5, 0.5, 1.0, 1.0]),
        "abmapper": ([1.0, 1.0, 1.0, 0.5], [1.0, 1.0, 1.0, 1.0]),
    }
    results = {}
    for run in sweep.runs:
        eps = success[run.method][run.seed]
        results[run.run_id] = {
            "eval": {"greedy": {"success_rate": sum(eps) / 4, "episode_success": eps}},
            "train_s": 1.0,
            "agent_steps_per_s": 100.0,
        }
    lra = [0.5, 0.5, 0.5, 0.5]
    row = {"success_rate": 0.5, "success_ci95": 0.0, "episode_success": lra}
    table = comparison.format_table(sweep, results, {"tiny": {"lra_star": row}})
    # BicNet over independent actors: (1+0.5+0.5+0.5 + 0.5+0.5+1+1) - (0+0+0.5+0.5 + 0+0.5+0.5+0.5)
    # over 8 episodes = (5.5 - 2.5) / 8 = +0.375.
    assert (
        "| BicNet actor over independent actors (independent critics): Mapper + BicNet - Mapper | g +37.5 +- "
        in table
    )
    # AB-Mapper minus LRA* + yield: both seeds' episodes against the same LRA* episodes.
    assert "| tiny (not in the paper) | -18.8 +- " in table  # Mapper: 2.5 / 8 - 0.5
    assert "+43.8 +- " in table  # AB-Mapper: 7.5 / 8 - 0.5
    assert "LRA* + yield" in table and "50.00 +- 0.00%" in table
