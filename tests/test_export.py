"""`abmapper export`: the exported actor (ONNX, TorchScript) acts as the RLlib module does."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from rllib_abmapper import cli
from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.examples import deploy_onnx
from rllib_abmapper.export import ExportedActor, example_inputs, export_actor
from rllib_abmapper.multi_agent_envs import team_observation
from rllib_abmapper.policies.checkpoint import CheckpointPolicy


def module_for(n=6, channels=5, view=15, vector=5, actions=9, **model_config):
    torch.manual_seed(0)
    obs = gym.spaces.Dict(
        {
            "grid": gym.spaces.Box(0, 1, (n, channels, view, view), np.float32),
            "vector": gym.spaces.Box(-1, 1, (n, vector), np.float32),
            "positions": gym.spaces.Box(0, 30, (n, 2), np.float32),
            "alive": gym.spaces.Box(0, 1, (n,), np.float32),
        }
    )
    module = ABMapperTorchRLModule(
        observation_space=obs,
        action_space=gym.spaces.MultiDiscrete([actions] * n),
        inference_only=True,
        model_config=model_config,
    )
    return module.eval()


def assert_same_greedy(module, exported, batch, seed, num_agents=None):
    grid, vector, positions, alive = example_inputs(module, batch, seed, num_agents)
    alive[0, 1:3] = 0.0  # some agents not alive in the first row
    obs = {"grid": grid, "vector": vector, "positions": positions, "alive": alive}
    with torch.no_grad():
        reference = module.actor_logits(obs).numpy()
    logits, actions = exported({k: v.numpy() for k, v in obs.items()})
    live = alive.numpy() > 0.5
    assert logits.shape == reference.shape and actions.shape == live.shape
    np.testing.assert_allclose(logits[live], reference[live], atol=1e-5)
    assert (actions[live] == reference.argmax(-1)[live]).all()
    assert (actions[~live] == 0).all()


@pytest.mark.parametrize(
    ("suffix", "model_config"),
    [
        (".onnx", {}),
        (".onnx", {"communication": "bilstm", "agent_order": "spatial", "encoder": "mlp"}),
        (".pt", {}),
        (".pt", {"communication": "bilstm", "agent_order": "spatial"}),
        (".pt", {"communication": "none", "encoder": "paper"}),
        (".onnx", {"encoder": "light", "mask_blocked_moves": True}),
        (".pt", {"mask_blocked_moves": True}),
        (".onnx", {"mask_blocked_moves": "occupied", "diagonal_corners": "forbid"}),
    ],
)
def test_exported_actor_equals_module_with_dynamic_batch_and_team(tmp_path, suffix, model_config):
    module = module_for(**model_config)
    path = tmp_path / f"actor{suffix}"
    info = export_actor(module, path)
    assert info["window_shape"] == [5, 15, 15] and info["num_actions"] == 9
    exported = ExportedActor(path)
    assert exported.meta["team_size"] == "any" and exported.meta["trained_num_agents"] == 6
    # Batch and team axes are free, whatever sizes the module was traced and trained with.
    for batch, agents in ((1, 6), (5, 6), (3, 1), (2, 2), (2, 40)):
        assert_same_greedy(module, exported, batch, seed=batch + agents, num_agents=agents)


def test_onnx_exports_in_one_process_all_keep_the_team_axis_free(tmp_path):
    # torch's exporter swaps BicNet's GRU for a loop only on the first export of a process
    # unless `export` empties the op's dispatch cache: the second file came out fixed at N.
    module = module_for(n=4)
    for k in range(3):
        export_actor(module, tmp_path / f"actor{k}.onnx")
        assert_same_greedy(module, ExportedActor(tmp_path / f"actor{k}.onnx"), 2, k, 7)


def inputs_of(module, num_agents, batch=1):
    """`example_inputs` as the dict of numpy arrays an `ExportedActor` takes."""
    names = ("grid", "vector", "positions", "alive")
    arrays = example_inputs(module, batch, num_agents=num_agents)
    return {k: v.numpy() for k, v in zip(names, arrays, strict=True)}


@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_export_errors_name_the_problem(tmp_path, suffix):
    module = module_for(n=3)
    with pytest.raises(ConfigError, match=r"must end in one of \['.onnx', '.pt'\]"):
        export_actor(module, tmp_path / "actor.zip")
    with pytest.raises(ConfigError, match="does not exist"):
        ExportedActor(tmp_path / f"missing{suffix}")
    export_actor(module, tmp_path / f"actor{suffix}")
    exported = ExportedActor(tmp_path / f"actor{suffix}")
    # Another view (obs_radius 5) or vector size: named, before the runtime sees it.
    with pytest.raises(ConfigError, match=r"grid of shape \(1, 4, 5, 11, 11\); expected \(B, N, 5"):
        exported(inputs_of(module_for(n=4, view=11), 4))
    with pytest.raises(ConfigError, match=r"vector of shape \(1, 4, 6\).*expected \(1, 4, 5\)"):
        exported(inputs_of(module_for(n=4, vector=6), 4))
    ragged = inputs_of(module, 4)
    ragged["alive"] = ragged["alive"][:, :3]
    with pytest.raises(ConfigError, match=r"alive of shape \(1, 3\); the grid gives B = 1, N = 4"):
        exported(ragged)
    assert cli.main(["export", str(tmp_path / "nowhere"), str(tmp_path / "a.onnx")]) == 2


@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_per_agent_mapper_export_keeps_its_team_size(tmp_path, suffix):
    # Mapper has one network per agent: its N is part of the weights, so of the graph.
    from rllib_abmapper.algorithms.mapper.mapper_rl_module import MapperTorchRLModule

    spaces = module_for(n=3)
    module = MapperTorchRLModule(
        observation_space=spaces.observation_space,
        action_space=spaces.action_space,
        inference_only=True,
        model_config={},
    ).eval()
    info = export_actor(module, tmp_path / f"mapper{suffix}")
    assert info["team_size"] == 3
    exported = ExportedActor(tmp_path / f"mapper{suffix}")
    assert_same_greedy(module, exported, batch=2, seed=0)
    with pytest.raises(ConfigError, match="one network per agent and takes exactly 3"):
        exported(inputs_of(module, 4))


def test_file_of_an_older_export_keeps_its_fixed_team_size(tmp_path):
    # Files written before team sizes were free store `grid_shape` with N, and were traced
    # with N fixed: they still refuse another N in one line, saying how to get a free one.
    module = module_for(n=3)
    export_actor(module, tmp_path / "new.pt")
    script = torch.jit.load(str(tmp_path / "new.pt"))
    old_meta = {"num_agents": 3, "num_actions": 9, "grid_shape": [3, 5, 15, 15], "vector_dim": 5}
    torch.jit.save(
        script, str(tmp_path / "old.pt"), _extra_files={"abmapper.json": json.dumps(old_meta)}
    )
    old = ExportedActor(tmp_path / "old.pt")
    assert old(inputs_of(module, 3))[1].shape == (1, 3)
    with pytest.raises(ConfigError, match=r"trained on \(3, 5, 15, 15\).*export it again"):
        old(inputs_of(module, 4))


# -- a real checkpoint ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_cli_export_acts_like_the_checkpoint_on_real_episodes(
    tiny_checkpoint, tmp_path, capsys, suffix
):
    out = tmp_path / f"policy{suffix}"
    assert cli.main(["export", tiny_checkpoint, str(out)]) == 0
    printed = capsys.readouterr().out
    assert "at 1, 4, 9 agents: 0 greedy actions differ" in printed
    assert "grid (B, N, 5, 15, 15)" in printed and "trained with 4" in printed

    exported = ExportedActor(out)
    reference = CheckpointPolicy(tiny_checkpoint, greedy=True)  # what `abmapper evaluate` runs
    world = GridWorld({"scenario": "tiny"})
    steps = finished_steps = 0
    for episode in range(4):
        grid, vector = world.reset(seed=episode)
        while not world.episode_over:
            obs = {k: v[None] for k, v in team_observation(world, grid, vector).items()}
            alive = world.status == ACTIVE
            _, actions = exported(obs)
            expected = reference.act(world)
            assert (actions[0][alive] == expected[alive]).all()
            assert (actions[0][~alive] == 0).all()
            finished_steps += int((~alive).any())
            # The same observation with agent 0 taken out: the others' messages change.
            obs["alive"][0, 0] = 0.0
            _, masked = exported(obs)
            with torch.no_grad():
                logits = reference.module.actor_logits(
                    {k: torch.from_numpy(v) for k, v in obs.items()}
                )
            live = obs["alive"][0] > 0.5
            assert (masked[0][live] == logits[0].argmax(-1).numpy()[live]).all()
            out = world.step(actions[0])
            grid, vector = out.grid, out.vector
            steps += 1
    assert steps > 10 and finished_steps > 0  # real episodes, some with finished robots


@pytest.mark.slow
def test_deploy_example_runs_episodes_with_the_exported_file(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "policy.onnx"
    assert cli.main(["export", tiny_checkpoint, str(out)]) == 0
    actor = ExportedActor(out)
    results = deploy_onnx.run_episodes(actor, {"scenario": "tiny"}, episodes=3)
    assert len(results) == 3 and all(0.0 <= r["success_rate"] <= 1.0 for r in results)
    # Same greedy policy, same seeds: the same episodes as `abmapper evaluate --greedy`.
    from rllib_abmapper.evaluation import evaluate

    report = evaluate({"scenario": "tiny"}, CheckpointPolicy(tiny_checkpoint, greedy=True), 3, 0)
    assert [r["success_rate"] for r in results] == [e["success_rate"] for e in report.episodes]
    assert deploy_onnx.main([str(out), "--episodes", "2"]) == 0
    assert "success rate" in capsys.readouterr().out


@pytest.mark.slow
def test_checkpoint_policy_yielding_only_stops_conflicting_movers(tiny_checkpoint, capsys):
    # Same sampling seed: both policies draw the same actions; yielding may only turn moves
    # into stays, and what is left never puts two of the team's movers on one cell.
    plain = CheckpointPolicy(tiny_checkpoint, seed=3)
    yielding = CheckpointPolicy(tiny_checkpoint, seed=3, yield_to_priority=True)
    world = GridWorld({"scenario": "tiny"})
    neighbours = world.grid_map.neighbours(world.config.connectivity)
    stopped = 0
    for episode in range(30):
        world.reset(seed=episode)
        while not world.episode_over:
            wanted, actions = plain.act(world), yielding.act(world)
            changed = actions != wanted
            assert (actions[changed] == 0).all()
            stopped += int(changed.sum())
            target = neighbours[world.hist[0], actions]
            movers = world.active & (actions != 0) & (target >= 0)
            assert np.unique(target[movers]).size == movers.sum()
            world.step(actions)
    assert stopped > 0  # conflicts did occur and were settled
    code = cli.main(
        ["evaluate", tiny_checkpoint, "--scenario", "tiny", "--episodes", "2", "--yield-conflicts"]
    )
    assert code == 0 and "sampled actions, yielding" in capsys.readouterr().out


def test_checkpoint_policy_names_a_vector_size_mismatch(tiny_checkpoint):
    policy = CheckpointPolicy(tiny_checkpoint)
    world = GridWorld({"scenario": "tiny", "observe_waiting": True})
    world.reset(seed=0)
    with pytest.raises(
        ConfigError, match=r"vectors of size 5; this scenario gives 6.*observe_wait"
    ):
        policy.act(world)
