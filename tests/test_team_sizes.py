"""Any team size: a checkpoint trained with 4 agents (`tiny`) acts for teams of 1, 7 and 40.

Through every way a user runs it: `evaluate` (Python and the CLI), `render`, `export` (`.onnx`
and `.pt`) and the exported file, which takes the module's greedy actions at every size. (Only channels,
view and vector size must be the training's: `policies/test_checkpoint_faults.py`.)
"""

import json

import numpy as np
import pytest
import torch
from cli_helpers import assert_one_line, run
from module_helpers import spaces
from PIL import Image

from rllib_abmapper import cli
from rllib_abmapper.algorithms.mapper.mapper_rl_module import MapperTorchRLModule
from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.exported_actor import ExportedActor
from rllib_abmapper.policies.checkpoint import CheckpointPolicy
from rllib_abmapper.team_form import team_observation

#: Team sizes, each with the `--set` overrides its map needs (40 robots do not fit tiny's 9 x 9).
SIZES = {1: [], 7: [], 40: ["map_height=20", "map_width=20"]}
#: A greedy decision whose top two logits are closer than this may flip with float rounding
#: between runtimes (logits are about 1 in size; float32 rounding is about 1e-7 of that).
TIE = 1e-5


def env_config(m):
    extra = dict(item.split("=") for item in SIZES[m])
    return {"scenario": "tiny", "num_agents": m, **{k: int(v) for k, v in extra.items()}}


def set_flags(m):
    return [f"--set=num_agents={m}", *(f"--set={item}" for item in SIZES[m])]


@pytest.mark.slow
@pytest.mark.parametrize("m", SIZES)
def test_evaluate_runs_the_checkpoint_at_any_team_size(tiny_checkpoint, m):
    batched = evaluate(env_config(m), CheckpointPolicy(tiny_checkpoint, seed=5), 4, batch_size=4)
    assert [e["num_agents"] for e in batched.episodes] == [m] * 4
    assert all(0.0 <= e["success_rate"] <= 1.0 for e in batched.episodes)
    # Sampled actions, episode by episode: one world at a time plays the same episodes.
    alone = evaluate(env_config(m), CheckpointPolicy(tiny_checkpoint, seed=5), 4, batch_size=1)
    np.testing.assert_equal(alone.episodes, batched.episodes)  # NaN extra time == NaN


@pytest.mark.slow
@pytest.mark.parametrize("m", SIZES)
def test_cli_evaluate_and_render_run_the_checkpoint_at_any_team_size(
    tiny_checkpoint, tmp_path, capsys, m
):
    lines = tmp_path / "eval.jsonl"
    argv = ["evaluate", tiny_checkpoint, "--scenario", "tiny", *set_flags(m), "--episodes", "2"]
    code, out, err = run([*argv, "--yield-conflicts", "--json", str(lines)], capsys)
    assert code == 0, err
    records = [json.loads(line) for line in lines.read_text().splitlines()]
    assert [r["num_agents"] for r in records if "episode" in r] == [m, m]
    assert "success_rate" in records[-1]["summary"] and "success_rate" in out

    gif = tmp_path / "episode.gif"
    argv = ["render", tiny_checkpoint, "--scenario", "tiny", *set_flags(m), "--out", str(gif)]
    code, out, err = run([*argv, "--greedy"], capsys)
    assert code == 0, err
    frames = int(out.split(": ")[1].split()[0])  # "wrote PATH: K frames, ..."
    with Image.open(gif) as image:
        assert image.n_frames == frames > 1


@pytest.fixture(scope="module")
def exported(tiny_checkpoint, tmp_path_factory):
    """`{suffix: path}`: the checkpoint's actor written by `abmapper export`."""
    out = tmp_path_factory.mktemp("exported")
    files = {}
    for suffix in (".onnx", ".pt"):
        files[suffix] = out / f"policy{suffix}"
        assert cli.main(["export", tiny_checkpoint, str(files[suffix])]) == 0
    return files


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
@pytest.mark.parametrize("m", SIZES)
def test_exported_file_takes_the_module_actions_at_any_team_size(
    tiny_checkpoint, exported, suffix, m
):
    actor = ExportedActor(exported[suffix])
    assert actor.meta["team_size"] == "any" and actor.meta["trained_num_agents"] == 4
    policy = CheckpointPolicy(tiny_checkpoint, greedy=True)  # what `evaluate --greedy` runs
    world = GridWorld(env_config(m))
    decisions = ties = 0
    for episode in range(3):
        grid, vector = world.reset(seed=episode)
        while not world.episode_over:
            obs = {k: v[None] for k, v in team_observation(world, grid, vector).items()}
            logits, actions = actor(obs)
            alive = world.status == ACTIVE
            assert logits.shape == (1, m, world.num_actions) and (actions[0][~alive] == 0).all()
            with torch.no_grad():
                ref = policy.module.actor_logits({k: torch.from_numpy(v) for k, v in obs.items()})
            top2 = np.sort(ref[0].numpy(), axis=-1)[:, -2:]
            near_tie = (top2[:, 1] - top2[:, 0] < TIE) & alive
            differ = (actions[0] != policy.act(world)) & alive
            assert not (differ & ~near_tie).any()
            decisions += int(alive.sum())
            ties += int(near_tie.sum())
            out = world.step(actions[0])  # the exported file drives the episode
            grid, vector = out.grid, out.vector
    assert decisions > 10 * m and ties <= decisions // 100


def test_per_agent_mapper_checkpoint_runs_only_at_its_team_size(tmp_path, capsys):
    # Mapper's actors are one network per agent slot: another team size has no weights.
    obs_space, action_space = spaces(4)
    module = MapperTorchRLModule(
        observation_space=obs_space, action_space=action_space, inference_only=True
    )
    module.save_to_path(tmp_path / "ckpt" / "learner_group" / "learner" / "rl_module" / "team")
    argv = ["evaluate", str(tmp_path / "ckpt"), "--scenario", "tiny", "--episodes", "1"]
    code, out, err = run(argv, capsys)
    assert code == 0 and "success_rate" in out, err
    code, out, err = run([*argv, "--set", "num_agents=5"], capsys)
    assert code == 2 and "success_rate" not in out
    assert_one_line(err, "MapperTorchRLModule has one network per agent, trained with 4 agents")
