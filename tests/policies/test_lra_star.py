import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from rllib_abmapper.cli import main
from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.evaluation import RandomPolicy, evaluate
from rllib_abmapper.lra_star_policy import LRAStarPolicy


def test_lra_star_far_above_random_on_crowded_1():
    lra = evaluate({"scenario": "crowded_1"}, LRAStarPolicy(seed=0), episodes=10, seed=100)
    rnd = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=10, seed=100)
    # Measured over 100+ episodes on several maps: LRA* 0.95-0.98, random 0.05-0.10.
    assert lra.summary()["success_rate"]["mean"] > 0.85
    assert rnd.summary()["success_rate"]["mean"] < 0.3


@pytest.mark.parametrize("scenario", ["tiny", "crowded_1", "crowded_2"])
def test_lra_star_without_dynamic_obstacles_never_collides(scenario):
    # Agents only enter free cells and settle contested ones by priority, so with no moving
    # obstacles (whose next move they can only guess) there is nothing to collide with.
    report = evaluate(
        {"scenario": scenario, "num_dynamic_obstacles": 0}, LRAStarPolicy(seed=1), episodes=5
    )
    for ep in report.episodes:
        assert ep["static_collisions"] == ep["dynamic_collisions"] == ep["agent_collisions"] == 0


def test_lra_star_actions_valid_and_zero_for_finished_agents():
    world = GridWorld({"scenario": "crowded_1", "seed": 3})
    world.reset()
    policy = LRAStarPolicy(seed=0)
    while not world.episode_over:
        actions = policy.act(world)
        assert actions.shape == (world.num_agents,)
        assert actions.min() >= 0 and actions.max() < world.num_actions
        assert (actions[world.status != ACTIVE] == 0).all()
        world.step(actions)


def test_lra_star_four_connected():
    report = evaluate({"scenario": "tiny", "connectivity": 4}, LRAStarPolicy(seed=0), episodes=5)
    assert report.summary()["success_rate"]["mean"] > 0.7


def test_evaluation_is_reproducible_and_seed_dependent():
    a = evaluate({"scenario": "tiny"}, LRAStarPolicy(seed=0), episodes=4, seed=7)
    b = evaluate({"scenario": "tiny"}, LRAStarPolicy(seed=0), episodes=4, seed=7)
    c = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=3, seed=8)
    d = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=3, seed=9)
    assert a.episodes == b.episodes
    assert c.episodes != d.episodes
    summary = a.summary()["success_rate"]
    assert 0.0 <= summary["mean"] <= 1.0 and summary["n"] == 4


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


def test_random_policy_shapes():
    world = GridWorld({"scenario": "tiny", "seed": 0})
    world.reset()
    actions = RandomPolicy(seed=0).act(world)
    assert actions.shape == (4,) and np.all((actions >= 0) & (actions < world.num_actions))


def test_settle_by_priority_lets_one_contender_per_cell_and_per_crossing_go():
    from rllib_abmapper.env.grid_map import GridMap
    from rllib_abmapper.env.move_conflicts import settle_by_priority

    gm = GridMap(np.zeros((4, 4), dtype=bool))
    cell = lambda r, c: r * 4 + c
    # 0 and 1 both enter (1, 1); 2 and 3 cross diagonally in the block at (2, 2); 4 moves alone;
    # 5 stays on its cell.
    src = np.array([cell(0, 0), cell(0, 2), cell(2, 2), cell(2, 3), cell(0, 3), cell(3, 0)])
    dst = np.array([cell(1, 1), cell(1, 1), cell(3, 3), cell(3, 2), cell(1, 3), cell(3, 0)])
    moving = np.array([True, True, True, True, True, False])
    go = settle_by_priority(src, dst, moving, np.array([0.2, 0.9, 0.7, 0.1, 0.5, 1.0]), gm)
    assert go.tolist() == [False, True, True, False, True, False]
    go = settle_by_priority(src, dst, moving, np.array([0.9, 0.2, 0.1, 0.7, 0.5, 1.0]), gm)
    assert go.tolist() == [True, False, False, True, True, False]
