"""The lean actor pass of evaluation gives the module's logits, and so the module's actions."""

import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
from rllib_abmapper.cli import main
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.policies.actor_pass import ActorPass
from rllib_abmapper.policies.checkpoint import DECISION_MARGIN, CheckpointPolicy
from rllib_abmapper.policies.logit_actions import decide
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.team_form import team_observation

# crowded_1_yield.yaml's actor first; then every other encoder, order, mask and BicNet kind.
MODELS = {
    "tuned": {"agent_order": "spatial", "encoder": "mlp", "mask_blocked_moves": "occupied"},
    "index_static_forbid": {
        "agent_order": "index",
        "encoder": "mlp",
        "mask_blocked_moves": "static",
        "diagonal_corners": "forbid",
    },
    "light_bilstm": {"encoder": "light", "communication": "bilstm", "mask_blocked_moves": "none"},
    "no_communication": {"communication": "none", "mask_blocked_moves": "occupied"},
}


def _module(model, env_config):
    torch.manual_seed(0)
    env = TeamMAPFEnv(env_config)
    module = ABMapperTorchRLModule(
        observation_space=env.observation_spaces["team"],
        action_space=env.action_spaces["team"],
        model_config={**model, "z_neighbours": 3},
        inference_only=True,
    )
    return module.eval()


def _env_config(name):
    """crowded I, with the corner rule the model `name` was built for."""
    if name == "index_static_forbid":
        return {"scenario": "crowded_1", "diagonal_corners": "forbid"}
    return {"scenario": "crowded_1"}


def _worlds(env_config, steps):
    """Worlds after `steps[b]` LRA* steps each: trails, and agents that have finished."""
    worlds = []
    for b, k in enumerate(steps):
        world = GridWorld(env_config)
        world.reset(seed=b)
        policy = LRAStarPolicy(seed=b)
        for _ in range(k):
            if world.episode_over:
                break
            world.step(policy.act(world))
        worlds.append(world)
    return worlds


def _relative_gap(lean, reference, alive):
    """Largest gap of the live agents' logits relative to their scale (finished agents' rows
    are not computed by the lean pass: they change no live agent's logits, see below)."""
    lean, reference = lean[alive], reference[alive]
    live = reference > -1e8
    np.testing.assert_array_equal(lean > -1e8, live)  # the same moves masked
    if not live.any():  # every episode over: nothing to compare
        return 0.0
    scale = 1.0 + np.abs(np.where(live, reference, 0.0)).max(-1, keepdims=True)
    return float((np.abs(lean - reference) / scale)[live].max())


@pytest.mark.parametrize("name", list(MODELS))
def test_lean_pass_gives_the_module_logits(name):
    env_config = _env_config(name)
    actor = ActorPass(_module(MODELS[name], env_config))
    assert actor.lean
    worlds = _worlds(env_config, [0, 3, 25, 40, 60])
    lean, alive = actor(worlds)
    reference, ref_alive = actor.reference(worlds)
    np.testing.assert_array_equal(alive, ref_alive)
    assert not alive.all() and alive.any()  # BicNet's sequences of several lengths
    assert _relative_gap(lean, reference, alive) < DECISION_MARGIN / 10
    # One world alone: the same numbers as that world in the batch, within rounding.
    b = int(np.flatnonzero(alive.any(1) & ~alive.all(1))[0])  # some agents finished
    one, _ = actor(worlds[b : b + 1])
    assert _relative_gap(one[0], reference[b], alive[b]) < DECISION_MARGIN / 10
    assert not lean[~alive].any()  # finished agents' rows are not computed


@given(st.lists(st.integers(0, 40), min_size=1, max_size=4))
@settings(max_examples=8, deadline=None)
def test_lean_pass_matches_for_any_mix_of_episode_stages(steps):
    env_config = {"scenario": "tiny"}
    actor = ActorPass(_module(MODELS["tuned"], env_config))
    worlds = _worlds(env_config, steps)
    lean, alive = actor(worlds)
    reference, _ = actor.reference(worlds)
    assert _relative_gap(lean, reference, alive) < DECISION_MARGIN / 10


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    module = _module(MODELS["tuned"], {"scenario": "crowded_1"})
    root = tmp_path_factory.mktemp("ckpt")
    module.save_to_path(str(root / "learner_group" / "learner" / "rl_module" / "team"))
    return str(root)


@pytest.mark.parametrize("flags", [{"greedy": True}, {}, {"shield": "pibt"}])
def test_evaluation_plays_the_module_forwards_episodes(checkpoint, flags):
    config = {"scenario": "crowded_1", "route_planning": "around_finished"}
    lean = CheckpointPolicy(checkpoint, **flags)
    module_forward = CheckpointPolicy(checkpoint, **flags)
    module_forward.actor.lean = False  # the module's `actor_logits` for every decision
    expected = evaluate(config, module_forward, episodes=5, seed=11, batch_size=1)
    for batch_size in (1, 4):
        got = evaluate(config, lean, episodes=5, seed=11, batch_size=batch_size)
        np.testing.assert_equal(got.episodes, expected.episodes)


def test_close_calls_follow_the_exact_forward_even_for_one_world():
    world = GridWorld({"scenario": "tiny"})
    world.reset(seed=0)
    n = world.num_agents
    exact = np.zeros((1, n, world.num_actions), np.float32)
    exact[..., 2] = 1.0  # action 2 by a margin of 1
    near = exact.copy()
    near[..., 3] = 1.0 + 3e-7  # the approximation ties it with action 3, which wins
    alive = np.ones((1, n), bool)

    def approximate(worlds):
        return near.copy(), alive

    actions = decide([world], approximate, None, None, "none", lambda w: (exact.copy(), alive))
    assert (actions == 2).all()
    assert (decide([world], approximate, None, None, "none") == 3).all()


def test_bf16_changes_the_logits_by_rounding_only(checkpoint):
    worlds = _worlds({"scenario": "crowded_1"}, [0, 10, 30])
    fp32, _ = CheckpointPolicy(checkpoint).actor(worlds)
    bf16_policy = CheckpointPolicy(checkpoint, precision="bf16")
    bf16, _ = bf16_policy.actor(worlds)
    live = fp32 > -1e8
    gap = np.abs(bf16 - fp32)[live].max()
    assert 0 < gap < 0.05  # it runs in bfloat16, and stays near the fp32 network
    assert (bf16.argmax(-1) == fp32.argmax(-1)).mean() > 0.95
    # A worker process of `evaluate` gets the same precision.
    copy = pickle.loads(pickle.dumps(bf16_policy))
    assert copy.precision == copy.actor.precision == "bf16"


def test_precision_refuses_other_values_by_name(checkpoint, capsys):
    with pytest.raises(ConfigError, match=r"^--precision: 'fp16'; allowed: fp32, bf16$"):
        CheckpointPolicy(checkpoint, precision="fp16")
    argv = ["evaluate", checkpoint, "--scenario", "crowded_1", "--episodes", "1"]
    assert main([*argv, "--precision", "fp16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("abmapper: argument --precision: invalid choice: 'fp16'")
    assert "'fp32', 'bf16'" in err and "\n" not in err
    assert main(["evaluate", "--scenario", "tiny", "--precision", "bf16"]) == 2
    assert "--precision bf16: for a CHECKPOINT only" in capsys.readouterr().err


def test_cli_evaluates_a_checkpoint_in_bf16(checkpoint, tmp_path, capsys):
    out = tmp_path / "bf16.jsonl"
    argv = ["evaluate", checkpoint, "--scenario", "crowded_1", "--episodes", "2"]
    assert main([*argv, "--precision", "bf16", "--json", str(out)]) == 0
    assert "sampled actions, bf16)" in capsys.readouterr().out
    assert len(out.read_text().splitlines()) == 4  # header, 2 episodes, summary


@pytest.mark.parametrize("name", list(MODELS))
def test_finished_agents_rows_change_no_live_logit_of_the_module(name):
    # Why evaluation need not build or forward finished agents' rows: the module's own
    # forward gives every live agent bit-identical logits whatever those rows hold.
    env_config = _env_config(name)
    actor = ActorPass(_module(MODELS[name], env_config))
    worlds = _worlds(env_config, [2, 3, 6, 7])
    obs = [team_observation(w, *w.last_observation) for w in worlds]
    batch = {k: torch.from_numpy(np.stack([o[k] for o in obs])) for k in obs[0]}
    alive = batch["alive"].numpy() > 0.5
    assert (~alive).any(1).all() and alive.any(1).all()  # finished and live agents everywhere
    with torch.inference_mode():
        expected = actor.module.actor_logits(batch).numpy()
        rng = np.random.default_rng(0)
        for fill in ("zeros", "noise"):
            changed = {k: v.clone() for k, v in batch.items()}
            for key in ("grid", "vector"):
                dead = changed[key][torch.from_numpy(~alive)]
                values = 0.0 if fill == "zeros" else rng.random(dead.shape, dtype=np.float32)
                changed[key][torch.from_numpy(~alive)] = torch.as_tensor(values)
            got = actor.module.actor_logits(changed).numpy()
            np.testing.assert_array_equal(got[alive], expected[alive])
            assert fill == "zeros" or not np.array_equal(got[~alive], expected[~alive])


@pytest.mark.parametrize("flags", [{"greedy": True}, {}, {"shield": "pibt"}])
def test_worlds_skip_finished_rows_and_play_the_same_episodes(checkpoint, flags):
    # Evaluation of an AB-Mapper checkpoint builds no finished agent's row; the episodes are
    # those of the module's forward on fully built observations (the loop before this change).
    config = {"scenario": "crowded_1", "route_planning": "around_finished"}
    lean = CheckpointPolicy(checkpoint, **flags)
    assert lean.observes_finished is False
    full = CheckpointPolicy(checkpoint, **flags)
    full.actor.lean = False
    assert full.observes_finished is True
    expected = evaluate(config, full, episodes=4, seed=21, batch_size=1)
    got = evaluate(config, lean, episodes=4, seed=21, batch_size=3)
    np.testing.assert_equal(got.episodes, expected.episodes)
    assert got.agent_steps == expected.agent_steps
    # And act_batch's actions are the full forward's, finished agents staying.
    worlds = _worlds(config, [3, 5, 7])
    states = [lean.episode_state(b) for b in range(3)]
    acted = lean.act_batch(worlds, states)
    for world in worlds:
        world.observe_finished = False
        world._observe()  # the same state observed as evaluation observes it
    skipped = lean.act_batch(worlds, [lean.episode_state(b) for b in range(3)])
    reference = full.act_batch(worlds, [full.episode_state(b) for b in range(3)])
    alive = np.stack([w.active for w in worlds])
    np.testing.assert_array_equal(skipped, acted)
    np.testing.assert_array_equal(skipped[alive], reference[alive])
    assert not skipped[~alive].any() and (~alive).any()
