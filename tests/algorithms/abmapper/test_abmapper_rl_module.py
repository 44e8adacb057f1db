import gymnasium as gym
import numpy as np
import pytest
import torch
from module_helpers import A, V, make_module, team_obs

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import (
    ABMapperTorchRLModule,
    parse_model_config,
)
from rllib_abmapper.env.config import ConfigError


@pytest.mark.parametrize("n", [2, 35, 175])
def test_shapes(n):
    module = make_module(n, z_neighbours=15)
    obs = team_obs(n, b=2)
    batch = {"obs": obs, "actions": torch.randint(0, A, (2, n))}
    with torch.no_grad():
        out = module.forward_exploration(batch)
        assert out["action_dist_inputs"].shape == (2, n * A)
        assert module.q_values(obs, batch["actions"]).shape == (2, n, A)
        assert module.compute_values(batch).shape == (2, n)
    dist = module.get_exploration_action_dist_cls().from_logits(out["action_dist_inputs"])
    actions = dist.sample()
    assert actions.shape == (2, n)
    assert dist.logp(actions).shape == (2,)


def test_inference_only_module_has_no_critic():
    module = make_module(4, inference_only=True)
    assert not hasattr(module, "critic") and not hasattr(module, "critic_encoder")
    full = make_module(4)
    n_actor = sum(p.numel() for p in full.actor_parameters())
    assert sum(p.numel() for p in module.parameters()) == n_actor


def test_model_config_rejects_unknown_and_bad_values():
    with pytest.raises(ConfigError, match="comunication"):
        parse_model_config({"comunication": "bigru"})
    with pytest.raises(ConfigError, match="agent_order"):
        parse_model_config({"agent_order": "random"})
    assert parse_model_config({"encoder": "paper", "fcnet_hiddens": [8]}).encoder == "paper"


def test_blocked_moves_are_masked_and_staying_never_is():
    from rllib_abmapper.env.grid_map import action_deltas

    module = make_module(3, mask_blocked_moves=True)
    obs = team_obs(3)
    obs["grid"][:, :, 0] = 0.0
    r = V // 2
    deltas = action_deltas(8)
    obs["grid"][:, 1, 0, r + deltas[2, 0], r + deltas[2, 1]] = 1.0  # a wall on agent 1's move 2
    obs["grid"][:, 2, 0] = 1.0  # agent 2 boxed in on every side (and its own cell marked)
    with torch.no_grad():
        probs = torch.softmax(module.actor_logits(obs), dim=-1)
    assert torch.all(probs[:, 1, 2] == 0) and torch.all(probs[:, 1, [0, 1, 3]] > 0)
    assert torch.all(probs[:, 0] > 0)  # nothing blocks agent 0
    assert torch.allclose(probs[:, 2, 0], torch.ones(2))  # only staying is left
    # Without the mask the same wall leaves the move possible.
    free = make_module(3)
    with torch.no_grad():
        assert torch.all(torch.softmax(free.actor_logits(obs), dim=-1)[:, 1, 2] > 0)


@pytest.mark.parametrize("mode, masked", [("static", False), ("occupied", True)])
def test_occupied_mode_masks_cells_units_stand_on_now_but_not_their_trails(mode, masked):
    from rllib_abmapper.env.grid_map import action_deltas

    module = make_module(3, mask_blocked_moves=mode)
    obs = team_obs(3)
    obs["grid"][:, :, :3] = 0.0
    r = V // 2
    d = action_deltas(8)
    obs["grid"][:, 0, 1, r + d[1, 0], r + d[1, 1]] = 1.0  # another agent on agent 0's move 1
    obs["grid"][:, 0, 2, r + d[3, 0], r + d[3, 1]] = 1.0  # a dynamic obstacle on its move 3
    obs["grid"][:, 0, 2, r + d[4, 0], r + d[4, 1]] = 0.75  # where an obstacle stood a step ago
    with torch.no_grad():
        probs = torch.softmax(module.actor_logits(obs), dim=-1)
    assert torch.all((probs[:, 0, [1, 3]] == 0) == masked)
    assert torch.all(probs[:, 0, [0, 2, 4, 5, 6, 7, 8]] > 0)
    assert torch.all(probs[:, 1:] > 0)


def test_bool_mask_option_still_loads_as_static():
    assert make_module(2, mask_blocked_moves=True).abm_config.mask_blocked_moves == "static"
    assert make_module(2, mask_blocked_moves=False).move_mask is None
    with pytest.raises(ConfigError, match="mask_blocked_moves"):
        make_module(2, mask_blocked_moves="occupid")


def test_blocked_move_mask_needs_the_default_observation():
    obs = gym.spaces.Dict(
        {
            "grid": gym.spaces.Box(0, 1, (2, 3, V, V), np.float32),
            "vector": gym.spaces.Box(-2, 2, (2, 3), np.float32),
            "positions": gym.spaces.Box(0, 100, (2, 2), np.float32),
            "alive": gym.spaces.Box(0, 1, (2,), np.float32),
        }
    )
    with pytest.raises(ConfigError, match="mask_blocked_moves"):
        ABMapperTorchRLModule(
            observation_space=obs,
            action_space=gym.spaces.MultiDiscrete([A] * 2),
            model_config={"z_neighbours": 1, "mask_blocked_moves": True},
        )


def padded(obs, extra):
    """`obs` with `extra` rows of agents that are not alive appended (how teams are padded)."""
    out = {key: value.clone() for key, value in obs.items()}
    b = obs["alive"].shape[0]
    noise = team_obs(extra, b=b, seed=9)
    for key in ("grid", "vector", "positions"):
        out[key] = torch.cat([out[key], noise[key]], dim=1)
    out["alive"] = torch.cat([out["alive"], torch.zeros(b, extra)], dim=1)
    return out


@pytest.mark.parametrize("order", ["index", "spatial"])
@pytest.mark.parametrize("m", [1, 2, 3, 9])
def test_a_module_built_for_4_agents_acts_and_values_at_any_team_size(order, m):
    # z = 3: at m <= 3 an agent has fewer than z others; the critic attends to those it has.
    module = make_module(4, z_neighbours=3, agent_order=order)
    obs = team_obs(m, b=2, seed=m)
    actions = torch.randint(0, A, (2, m), generator=torch.Generator().manual_seed(m))
    big, big_actions = padded(obs, 3), torch.cat([actions, torch.zeros(2, 3, dtype=torch.long)], 1)
    with torch.no_grad():
        logits = module.forward_inference({"obs": obs})["action_dist_inputs"]
        q = module.q_values(obs, actions)
        values = module.compute_values({"obs": obs, "actions": actions})
        # The same team padded with 3 rows that are not alive: the live agents' outputs do not
        # change (what a team padded to a larger size relies on).
        big_logits = module.actor_logits(big)
        big_q = module.q_values(big, big_actions)
    assert logits.shape == (2, m * A) and q.shape == (2, m, A) and values.shape == (2, m)
    assert torch.isfinite(q).all() and torch.isfinite(values).all()
    torch.testing.assert_close(big_logits[:, :m], logits.reshape(2, m, A), atol=1e-6, rtol=0)
    torch.testing.assert_close(big_q[:, :m], q, atol=1e-6, rtol=0)
