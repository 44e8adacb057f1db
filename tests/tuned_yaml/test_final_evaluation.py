"""`final_evaluation:` of a tuned YAML: checked before Ray, and its printed commands rerun it."""

from __future__ import annotations

import dataclasses
import json
import re
import shlex
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper import cli, final_evaluation, tuned_yaml
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.final_evaluation import (
    DEFAULTS,
    FinalEvaluation,
    rerun_command,
    run_final_evaluation,
    run_final_evaluations,
)

ROOT = Path(__file__).resolve().parents[2]
QUICK_START = ROOT / "tuned_examples" / "abmapper" / "crowded_1.yaml"


def _experiment(final_evaluation, env_config=None, **spec):
    return {
        "exp": {
            "run": "ABMapper",
            "env": "abmapper_team",
            "final_evaluation": final_evaluation,
            "config": {"env_config": env_config or {"scenario": "tiny"}},
            **spec,
        }
    }


def test_quick_start_yaml_compares_with_lra_star_on_maps_it_never_trained_on():
    (exp,) = tuned_yaml.load_experiments(QUICK_START)
    evaluation = exp.final_evaluation
    assert exp.stop == {"num_env_steps_sampled_lifetime": 61440}
    assert evaluation.baseline == "lra_star"
    assert evaluation.map_seeds == (100, 101, 102, 103, 104)  # training uses map_seed 0
    assert (evaluation.episodes, evaluation.seed) == (100, 50000)
    # The training world's rules, without what only changes rewards or training.
    assert evaluation.env_config == {
        "scenario": "crowded_1",
        "agent_conflicts": "yield",
        "route_planning": "around_finished",
    }


@pytest.mark.parametrize(
    ("raw", "env_config", "spec", "needle"),
    [
        ({"episodes": 0}, None, {}, "final_evaluation.episodes: expected an integer >= 1, got 0"),
        ({"map_seeds": [100, 100]}, None, {}, "map_seeds: expected a list of distinct integers"),
        ({"map_seeds": [0, 100]}, None, {}, "map_seeds: 0 is the map the policy trains on"),
        ({"map_seeds": [7]}, {"scenario": "tiny", "map_seed": 7}, {}, "7 is the map the policy"),
        ({"baseline": "lra"}, None, {}, "allowed: lra_star, lra_star_no_yield, random, or null"),
        ({"greedy": "yes"}, None, {}, "final_evaluation.greedy: expected true or false"),
        ({"shield": "pbit"}, None, {}, "final_evaluation.shield: unknown shield 'pbit'; allowed:"),
        (
            {"shield": "pibt", "yield_conflicts": True},
            None,
            {},
            "final_evaluation.yield_conflicts: true is shield: yield, but shield is 'pibt'",
        ),
        (
            {"shield": "pibt", "shield_priority": "stuk"},
            None,
            {},
            "final_evaluation.shield_priority: unknown priority 'stuk'; allowed: slack, stuck",
        ),
        (
            {"shield": "pibt", "reroute_after": -1},
            None,
            {},
            "final_evaluation.reroute_after: expected an integer >= 0 (0: off), got -1",
        ),
        (
            {"shield_priority": "stuck"},
            None,
            {},
            "final_evaluation.shield_priority: for baseline: lra_star with shield: pibt only; "
            + "got baseline: lra_star, shield: none",
        ),
        (
            {"shield": "pibt", "baseline": "random", "reroute_after": 2},
            None,
            {},
            "final_evaluation.reroute_after: for baseline: lra_star with shield: pibt only",
        ),
        ({"episode": 5}, None, {}, "unknown key 'episode'; allowed: episodes, map_seeds"),
        ({"set": {"num_agent": 3}}, None, {}, "env_config.num_agent: unknown key"),
        (
            {"set": {"map_seed": 3}},
            None,
            {},
            "final_evaluation.set.map_seed: the maps are map_seeds",
        ),
        ({}, None, {"num_samples": 2}, "evaluates the one policy an experiment trains"),
        (
            {},
            {"scenario": "tiny", "map_ascii": "A..a", "num_agents": 1, "num_dynamic_obstacles": 0},
            {},
            "the env reads its map from map_ascii",
        ),
        ([100], None, {}, "final_evaluation: expected a mapping with keys episodes"),
        (
            {},
            {"scenario": "tiny", "tasks": "lifelong"},
            {},
            "final_evaluation: compares one-shot success rates, but the evaluation world has tasks",
        ),
        (
            {},
            {"scenario": "tiny", "episode_sampling": {"num_agents": [2, 4]}},
            {},
            "final_evaluation: plays one fixed setting, but the training env draws its settings "
            + "per episode (env_config.episode_sampling); evaluate one team size and map family "
            + "at a time: set: {episode_sampling: null, num_agents: 35",
        ),
    ],
)
def test_bad_final_evaluation_is_refused_naming_the_key(raw, env_config, spec, needle):
    with pytest.raises(ConfigError, match=re.escape(needle)) as err:
        tuned_yaml.parse_experiments(_experiment(raw, env_config, **spec), "f.yaml")
    assert str(err.value).startswith("f.yaml: experiment 'exp': final_evaluation")


def test_final_evaluation_of_a_sampled_run_evaluates_the_one_setting_set_names():
    env_config = {"scenario": "tiny", "episode_sampling": {"num_agents": [2, 4]}}
    raw = {"set": {"episode_sampling": None, "num_agents": 4}}
    (exp,) = tuned_yaml.parse_experiments(_experiment(raw, env_config), "f.yaml")
    world = exp.final_evaluation.world(100)
    assert world["num_agents"] == 4 and world.get("episode_sampling") is None


def test_final_evaluation_needs_the_team_env():
    data = _experiment({}, {"scenario": "tiny", "flatten_observations": True})
    data["exp"]["env"] = "abmapper_per_agent"
    with pytest.raises(ConfigError, match="plays checkpoints of the team env; env is "):
        tuned_yaml.parse_experiments(data, "f.yaml")


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 200),
    st.floats(allow_nan=False),
    st.text(max_size=8),
    st.lists(st.integers(-2, 120), max_size=4),
    st.dictionaries(st.sampled_from(["num_agents", "map_seed", "bogus"]), st.integers(-1, 9)),
)


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.sampled_from([*DEFAULTS, "episode", "maps"]), _VALUES, max_size=5))
def test_any_final_evaluation_is_valid_or_one_line_per_problem(raw):
    try:
        (exp,) = tuned_yaml.parse_experiments(_experiment(raw), "f.yaml")
    except ConfigError as err:
        lines = str(err).splitlines()
        assert lines
        assert all(line.startswith("f.yaml: experiment 'exp': final_evaluation") for line in lines)
        return
    evaluation = exp.final_evaluation
    assert evaluation.episodes >= 1 and evaluation.seed >= 0
    assert evaluation.map_seeds and 0 not in evaluation.map_seeds


_SETTINGS = st.dictionaries(
    st.sampled_from(["agent_conflicts", "num_agents", "rewards_like", "label", "flag"]),
    st.one_of(
        st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=10),
        st.integers(),
        st.floats(allow_nan=False, allow_infinity=False),
        st.booleans(),
        st.dictionaries(st.text(max_size=4), st.floats(allow_nan=False), max_size=3),
    ),
    max_size=4,
)


@settings(max_examples=100, deadline=None)
@given(_SETTINGS)
def test_printed_command_sets_exactly_the_evaluation_world(world):
    evaluation = FinalEvaluation(
        3, (100,), 50000, "lra_star", False, "pibt", {"scenario": "tiny", **world}
    )
    words = shlex.split(rerun_command(evaluation, "checkpoint", 100, Path("/x/checkpoint_000001")))
    args = cli.build_parser().parse_args(words[1:])
    assert (args.checkpoint, args.scenario, args.episodes, args.seed) == (
        "/x/checkpoint_000001", "tiny", 3, 50000,
    )  # fmt: skip
    assert args.shield == "pibt" and not args.greedy
    assert cli._key_values(args.set, "--set") == {**world, "map_seed": 100}
    # The baseline acts through the same shield; a random baseline has none to take.
    baseline = cli.build_parser().parse_args(
        shlex.split(rerun_command(evaluation, "lra_star", 100))[1:]
    )
    assert (baseline.policy, baseline.shield) == ("lra_star", "pibt")
    assert "--shield" not in rerun_command(evaluation, "random", 100)


def test_shield_priority_and_reroute_reach_the_baseline_and_its_printed_command():
    raw = {"shield": "pibt", "shield_priority": "stuck", "reroute_after": 2}
    (exp,) = tuned_yaml.parse_experiments(_experiment(raw, None), "f.yaml")
    evaluation = exp.final_evaluation
    assert (evaluation.shield_priority, evaluation.reroute_after) == ("stuck", 2)
    words = shlex.split(rerun_command(evaluation, "lra_star", 100))
    args = cli.build_parser().parse_args(words[1:])
    assert (args.shield, args.shield_priority, args.reroute_after) == ("pibt", "stuck", 2)
    # The learned team's command takes neither (they are LRA*'s shield options).
    assert "--reroute-after" not in rerun_command(evaluation, "checkpoint", 100)
    # The baseline plays what the printed command plays.
    played, rerun = final_evaluation._baseline_policy(evaluation), cli._make_policy(args)
    assert type(played) is type(rerun)
    assert (played.priority, played.reroute_after) == (rerun.priority, rerun.reroute_after)
    assert (played.priority, played.reroute_after) == ("stuck", 2)


def test_yield_conflicts_is_the_old_spelling_of_shield_yield():
    (exp,) = tuned_yaml.parse_experiments(_experiment({"yield_conflicts": True}, None), "f.yaml")
    assert exp.final_evaluation.shield == "yield"
    assert "--shield yield" in rerun_command(exp.final_evaluation, "checkpoint", 100)


def test_nothing_is_evaluated_after_a_failed_or_searched_training(tmp_path, capsys):
    (exp,) = tuned_yaml.load_experiments(QUICK_START)
    run_final_evaluations([exp], tmp_path, trained=False)  # would fail: no checkpoint there
    run_final_evaluations([dataclasses.replace(exp, num_samples=3)], tmp_path)
    assert "final evaluation of abmapper-crowded-1 skipped: it trained 3 trials" in (
        capsys.readouterr().err
    )


# -- a real checkpoint (test_export's: one iteration of ABMapper on tiny) -------------------------


def _success_rate(stdout: str) -> float:
    return 100 * float(re.search(r"^success_rate\s+([\d.]+)", stdout, re.MULTILINE).group(1))


@pytest.mark.slow
def test_printed_commands_rerun_each_map_and_results_are_written_map_by_map(
    tiny_checkpoint,
    tmp_path,
    capsys,
):
    evaluation = FinalEvaluation(
        4,
        (100, 101),
        50000,
        "lra_star",
        False,
        "none",
        {"scenario": "tiny", "agent_conflicts": "yield"},
    )
    result = run_final_evaluation("exp", evaluation, tiny_checkpoint, out_dir=tmp_path)
    printed = capsys.readouterr().out
    name = re.escape(Path(tiny_checkpoint).name)  # the row names the checkpoint folder
    assert re.search(rf"learned \({name}\)\s+[\d.]+% \+- [\d.]+", printed)
    assert "learned - lra_star, paired over the same episodes" in printed
    saved = json.loads((tmp_path / "final_evaluation.json").read_text())  # strict JSON
    assert saved["maps_done"] == [100, 101]
    assert saved == json.loads(
        json.dumps(result, default=str, allow_nan=True).replace("NaN", "null")
    )
    loops = re.findall(
        r"^  for m in 100 101; do (.*) --set map_seed=\$m; done$", printed, re.MULTILINE
    )
    assert len(loops) == 2
    for (label, stored), loop in zip(saved["policies"].items(), loops, strict=True):
        assert len(stored["episodes"]) == 8, label
        for map_seed, rate in zip((100, 101), stored["success_per_map"], strict=True):
            words = shlex.split(f"{loop} --set map_seed={map_seed}")
            assert cli.main(words[1:]) == 0
            assert _success_rate(capsys.readouterr().out) == pytest.approx(100 * rate, abs=1e-9)
