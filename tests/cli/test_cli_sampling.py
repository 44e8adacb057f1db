"""`abmapper evaluate`, `render` and `bound` play one fixed setting: `episode_sampling` is refused."""

from __future__ import annotations

from rllib_abmapper.cli import main


def test_cli_evaluate_render_and_bound_refuse_episode_sampling_in_one_line(capsys, tmp_path):
    # They play one fixed setting: a spec would be ignored, the numbers those of the base only.
    spec = ["--set", "episode_sampling={num_agents: [2, 4]}"]
    for argv in (
        ["evaluate", "--scenario", "tiny", "--episodes", "1"],
        ["render", "--scenario", "tiny", "--out", str(tmp_path / "a.gif")],
        ["render", "--scenario", "tiny", "--ascii"],
        ["bound", "--scenario", "tiny", "--episodes", "1"],
    ):
        assert main([*argv, *spec]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0, err
        assert err.startswith(f"abmapper: --set episode_sampling: abmapper {argv[0]} plays one"), (
            err
        )
        assert "--set num_agents=" in err
    assert not (tmp_path / "a.gif").exists()
    # The way out the message gives: one size at a time.
    assert main(["evaluate", "--scenario", "tiny", "--episodes", "1", "--set", "num_agents=2"]) == 0
