import json
import subprocess
import sys

from PIL import Image

from rllib_abmapper.cli import main


def test_cli_evaluate_writes_json(tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["evaluate", "--scenario", "tiny", "--episodes", "3", "--json", str(out)])
    assert rc == 0
    assert "success_rate" in capsys.readouterr().out
    lines = [json.loads(line) for line in out.read_text().splitlines()]  # JSON lines
    assert [r["episode"] for r in lines if "episode" in r] == [0, 1, 2]
    assert set(lines[-1]["summary"]) >= {"success_rate", "collision_rate", "extra_time"}


def test_cli_render_writes_gif(tmp_path):
    gif = tmp_path / "sub" / "episode.gif"
    rc = main(["render", "--scenario", "tiny", "--out", str(gif), "--cell-px", "6"])
    assert rc == 0
    with Image.open(gif) as im:
        assert im.n_frames > 1
        assert im.size == (9 * 6, 9 * 6)


def test_cli_rejects_typo_with_hint(capsys):
    rc = main(["evaluate", "--scenario", "tiny", "--episodes", "1", "--set", "num_agent=3"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "num_agent" in err and "did you mean 'num_agents'" in err


def test_cli_rejects_impossible_scenario(capsys):
    rc = main(["evaluate", "--scenario", "tiny", "--set", "num_agents=500"])
    assert rc == 2
    assert "num_agents" in capsys.readouterr().err


def test_console_script_installed():
    out = subprocess.run(
        [sys.executable, "-m", "rllib_abmapper.cli", "scenarios"],
        capture_output=True,
        text=True,
        check=True,
    )
    for name in ("crowded_1", "crowded_2", "crowded_3", "non_crowded"):
        assert name in out.stdout


def test_cli_evaluate_lifelong_reports_throughput(tmp_path, capsys):
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--policy", "lra_star", "--scenario", "tiny", "--episodes", "3"]
    argv += ["--set", "tasks=lifelong", "--set", "horizon=40", "--json", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "throughput" in printed and "goals_per_agent" in printed
    assert "success_rate" not in printed
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    episodes = [r for r in lines if "episode" in r]
    assert [r["episode_length"] for r in episodes] == [40.0, 40.0, 40.0]
    assert all(r["throughput"] == r["goals_reached"] / 40 > 0 for r in episodes)
    summary = lines[-1]["summary"]
    assert set(summary) == {"throughput", "goals_per_agent", "collision_rate"}
    mean = sum(r["throughput"] for r in episodes) / 3
    assert summary["throughput"]["mean"] == mean and summary["throughput"]["n"] == 3


def test_cli_render_lifelong_draws_every_step_up_to_the_horizon(tmp_path, capsys):
    gif = tmp_path / "lifelong.gif"
    argv = ["render", "--policy", "lra_star", "--scenario", "tiny", "--out", str(gif)]
    assert main([*argv, "--set", "tasks=lifelong", "--set", "horizon=25"]) == 0
    assert "26 frames, throughput" in capsys.readouterr().out  # the start and 25 steps
    with Image.open(gif) as im:
        assert im.n_frames == 26


def test_cli_bound_refuses_lifelong_tasks_in_one_line(capsys):
    argv = ["bound", "--scenario", "tiny", "--episodes", "1", "--set", "tasks=lifelong"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("abmapper: --set tasks:"), err


def test_cli_stuck_priority_and_reroute_play_the_guided_shield_episodes(tmp_path, capsys):
    from rllib_abmapper.evaluation import evaluate
    from rllib_abmapper.policies.guided_pibt import GuidedPIBTPolicy

    out = tmp_path / "stuck.jsonl"
    argv = ["evaluate", "--shield", "pibt", "--shield-priority", "stuck", "--reroute-after", "2"]
    argv += ["--episodes", "3"]
    assert main([*argv, "--scenario", "crowded_1", "--seed", "7", "--json", str(out)]) == 0
    assert "stuck priority" in capsys.readouterr().out
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    played = [r["sum_of_costs"] for r in sorted(lines[1:-1], key=lambda r: r["episode"])]
    guided = GuidedPIBTPolicy(priority="stuck", reroute_after=2)
    direct = evaluate({"scenario": "crowded_1"}, guided, 3, seed=7)
    assert played == [e["sum_of_costs"] for e in direct.episodes]
