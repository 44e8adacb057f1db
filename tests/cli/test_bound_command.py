"""`abmapper bound`: the table, the JSON lines as episodes end, one-line refusals of bad input."""

from __future__ import annotations

import json

import pytest
from cli_helpers import assert_one_line, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def test_bound_prints_the_three_rates_and_streams_json(tmp_path, capsys):
    out = tmp_path / "sub" / "bound.jsonl"
    argv = ["bound", "--scenario", "tiny", "crowded_2", "--episodes", "2", "--seed", "7"]
    code, text, err = run([*argv, "--set", "num_agents=6", "--json", str(out)], capsys)
    assert code == 0, err
    for scenario in ("tiny", "crowded_2"):
        assert f"{scenario}: 2 episodes" in text
    for label in ("hindsight bound", "prioritized", "LRA* (yield)", "(paired)"):
        assert label in text
    assert "rule violations of the prioritized plans: 0;" in text
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert lines[0]["bound"]["scenarios"] == ["tiny", "crowded_2"]
    episodes = [r for r in lines if "episode" in r]
    assert [(r["scenario"], r["seed"]) for r in episodes] == [
        ("tiny", 7),
        ("tiny", 8),
        ("crowded_2", 7),
        ("crowded_2", 8),
    ]
    for r in episodes:
        assert 1.0 >= r["bound"] >= r["prioritized"] >= 0.0
        assert r["bound"] >= r["lra_star"] and r["violations"] == 0
    summaries = [r for r in lines if "summary" in r]
    assert [s["scenario"] for s in summaries] == ["tiny", "crowded_2"]
    first = summaries[0]["summary"]
    mean = 100 * sum(r["bound"] for r in episodes[:2]) / 2
    assert first["bound"]["mean"] == pytest.approx(mean)


def test_map_seeds_pool_the_maps_of_a_scenario(tmp_path, capsys):
    out = tmp_path / "bound.jsonl"
    argv = ["bound", "--scenario", "tiny", "--episodes", "1", "--map-seeds", "3", "4"]
    code, text, _ = run([*argv, "--json", str(out)], capsys)
    assert code == 0 and "tiny, map_seed [3, 4]: 2 episodes" in text
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["map_seed"] for r in rows if "episode" in r] == [3, 4]


@pytest.mark.parametrize(
    ("argv", "parts"),
    [
        (["--episodes", "0"], ["--episodes", ">= 1"]),
        (["--seed", "-1"], ["--seed", "[0, 4294967295]"]),
        (["--map-seeds", "x"], ["--map-seeds"]),
        (["--map-seeds", "1", "--set", "map_seed=2"], ["--map-seeds", "map_seed"]),
        (["--set", "num_agents=999"], ["num_agents", "allowed"]),
        (["--set", "connectivity=5"], ["connectivity"]),
        (["--set", "budget_factr=2"], ["budget_factr", "did you mean 'budget_factor'"]),
        (["--scenario", "nope"], ["--scenario", "crowded_1"]),
    ],
)
def test_bad_input_is_one_line_before_any_episode(argv, parts, tmp_path, capsys):
    out = tmp_path / "bound.jsonl"
    code, text, err = run(["bound", "--scenario", "tiny", *argv, "--json", str(out)], capsys)
    assert code == 2 and text == ""
    assert_one_line(err, *parts)
    assert not out.exists()


def test_an_unwritable_json_path_is_refused(tmp_path, capsys):
    code, _, err = run(["bound", "--scenario", "tiny", "--json", str(tmp_path)], capsys)
    assert code == 2
    assert_one_line(err, "--json", "is a folder")


numbers = st.one_of(st.integers(-2, 2).map(str), st.sampled_from(["x", "", "1.5", "1e2"]))


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    episodes=numbers,
    seed=numbers,
    maps=st.lists(numbers, max_size=2),
    sets=st.lists(st.sampled_from(["num_agents=3", "map_seed=1", "goal_range=0", "x"]), max_size=2),
)
def test_any_arguments_run_or_give_one_line(episodes, seed, maps, sets, capsys):
    argv = ["bound", "--scenario", "tiny", "--episodes", episodes, "--seed", seed]
    if maps:
        argv += ["--map-seeds", *maps]
    for item in sets:
        argv += ["--set", item]
    code, text, err = run(argv, capsys)
    if code == 0:
        assert "hindsight bound" in text and err == ""
    else:
        assert code == 2 and text == ""
        assert_one_line(err)
