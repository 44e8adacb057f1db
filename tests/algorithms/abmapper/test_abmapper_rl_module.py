import gymnasium as gym
import numpy as np
import pytest
import torch

from rllib_abmapper.algorithms.abmapper.abmapper_learner import abmapper_losses, soft_update
from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import (
    ABMapperTorchRLModule,
    parse_model_config,
)
from rllib_abmapper.algorithms.abmapper.per_agent_targets import (
    PA_ADVANTAGES,
    PA_EXPERT_ACTIONS,
    PA_TD_TARGETS,
    PA_VALUE_TARGETS,
    per_agent_gae,
)
from rllib_abmapper.algorithms.abmapper.team_categorical import team_categorical
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.models.agent_order import hilbert_index, sequence_order
from rllib_abmapper.models.attention_critic import NearestAttentionCritic, nearest_neighbours
from rllib_abmapper.models.bicnet import BicNet

C, V, D, A = 5, 15, 5, 9


def spaces(n):
    obs = gym.spaces.Dict(
        {
            "grid": gym.spaces.Box(0, 1, (n, C, V, V), np.float32),
            "vector": gym.spaces.Box(-2, 2, (n, D), np.float32),
            "positions": gym.spaces.Box(0, 100, (n, 2), np.float32),
            "alive": gym.spaces.Box(0, 1, (n,), np.float32),
        }
    )
    return obs, gym.spaces.MultiDiscrete([A] * n)


def make_module(n, inference_only=False, **model):
    obs, act = spaces(n)
    torch.manual_seed(0)
    return ABMapperTorchRLModule(
        observation_space=obs,
        action_space=act,
        inference_only=inference_only,
        model_config={"z_neighbours": 3, **model},
    )


def team_obs(n, b=2, seed=0, dead=()):
    g = torch.Generator().manual_seed(seed)
    alive = torch.ones(b, n)
    for k in dead:
        alive[:, k] = 0.0
    return {
        "grid": (torch.rand(b, n, C, V, V, generator=g) > 0.7).float(),
        "vector": torch.rand(b, n, D, generator=g) * 2 - 1,
        "positions": torch.randint(0, 30, (b, n, 2), generator=g).float(),
        "alive": alive,
    }


def changed(obs, k):
    out = {key: v.clone() for key, v in obs.items()}
    out["grid"][:, k] = 1.0 - out["grid"][:, k]
    out["vector"][:, k] += 0.5
    return out


@pytest.mark.parametrize("order", ["index", "spatial"])
def test_bicnet_couples_agents(order):
    module = make_module(6, agent_order=order)
    obs = team_obs(6)
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 4))
    # Agent 4's observation moves agent 1's logits: messages travel along the agent sequence.
    assert not torch.allclose(base[:, 1], other[:, 1])


def test_without_recurrent_net_agents_are_independent():
    module = make_module(6, communication="none")
    obs = team_obs(6)
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 4))
    assert torch.allclose(base[:, [0, 1, 2, 3, 5]], other[:, [0, 1, 2, 3, 5]])
    assert not torch.allclose(base[:, 4], other[:, 4])


def test_finished_agents_are_cut_off_the_sequence():
    module = make_module(6)
    obs = team_obs(6, dead=(2,))
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 2))
    # A finished agent sends no message: its observation changes nobody else's logits.
    live = [0, 1, 3, 4, 5]
    assert torch.allclose(base[:, live], other[:, live])
    features = torch.randn(2, 6, 8)
    alive = torch.ones(2, 6, dtype=torch.bool)
    alive[:, 2] = False
    out = BicNet(8, 4)(features, alive, torch.zeros(2, 6, 2))
    assert torch.all(out[:, 2] == 0)


def test_bicnet_gradient_reaches_every_live_agent():
    net = BicNet(8, 4)
    features = torch.randn(1, 5, 8, requires_grad=True)
    alive = torch.tensor([[True, True, False, True, True]])
    net(features, alive, torch.zeros(1, 5, 2))[0, 0].sum().backward()
    touched = features.grad[0].abs().sum(-1) > 0
    assert touched.tolist() == [True, True, False, True, True]


@pytest.mark.parametrize("kind", ["bigru", "bilstm"])
def test_bicnet_equals_a_packed_bidirectional_net(kind):
    # The two-net layout must compute exactly what a packed bidirectional GRU/LSTM computes.
    from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

    torch.manual_seed(0)
    net = BicNet(8, 4, kind)
    ref = (torch.nn.GRU if kind == "bigru" else torch.nn.LSTM)(
        8, 4, batch_first=True, bidirectional=True
    )
    with torch.no_grad():
        for name, p in net.rnn.named_parameters():
            getattr(ref, name).copy_(p)
            getattr(ref, name + "_reverse").copy_(getattr(net.rnn_backward, name))
    features = torch.randn(3, 7, 8)
    alive = torch.rand(3, 7) > 0.4
    alive[2] = True
    lengths = alive.sum(1).clamp(min=1)
    seq = torch.stack([torch.cat([f[a], f[~a]]) for f, a in zip(features, alive, strict=True)])
    packed = pack_padded_sequence(seq, lengths, batch_first=True, enforce_sorted=False)
    expected, _ = pad_packed_sequence(ref(packed)[0], batch_first=True, total_length=7)
    out = net(features, alive, torch.zeros(3, 7, 2))
    for b in range(3):
        assert torch.allclose(out[b][alive[b]], expected[b, : int(alive[b].sum())], atol=1e-6)
        assert torch.all(out[b][~alive[b]] == 0)


def test_nearest_neighbours_match_brute_force():
    rng = np.random.default_rng(0)
    pos = rng.permutation(400)[:12]
    positions = torch.tensor(np.stack(np.divmod(pos, 20), axis=1)[None], dtype=torch.float32)
    alive = torch.ones(1, 12, dtype=torch.bool)
    alive[0, 7] = False
    index, valid = nearest_neighbours(positions, alive, 3)
    assert valid.all()
    p = positions[0].numpy()
    for j in range(12):
        d = np.linalg.norm(p - p[j], axis=1)
        d[j] = np.inf
        d[7] = np.inf
        assert set(index[0, j].tolist()) == set(np.argsort(d, kind="stable")[:3].tolist())


def test_attention_support_is_exactly_the_z_nearest():
    torch.manual_seed(0)
    critic = NearestAttentionCritic(feature_dim=8, num_actions=A, z=2, heads=2, attention_dim=8)
    # Agent 0 at the origin; 1 and 2 close; 3 and 4 far away.
    positions = torch.tensor([[[0, 0], [0, 1], [1, 0], [9, 9], [8, 9]]], dtype=torch.float32)
    alive = torch.ones(1, 5, dtype=torch.bool)
    features = torch.randn(1, 5, 8)
    actions = torch.tensor([[0, 1, 2, 3, 4]])
    q, alpha = critic(features, actions, positions, alive, need_weights=True)
    assert alpha.shape == (1, 5, 2, 2)
    assert torch.allclose(alpha.sum(-1), torch.ones(1, 5, 2))  # all weight on the 2 nearest
    for far in (3, 4):
        f2, a2 = features.clone(), actions.clone()
        f2[0, far] += 5.0
        a2[0, far] = 8
        q2, _ = critic(f2, a2, positions, alive)
        assert torch.equal(q[0, 0], q2[0, 0])  # exactly no influence
    f3 = features.clone()
    f3[0, 1] += 5.0
    q3, _ = critic(f3, actions, positions, alive)
    assert not torch.allclose(q[0, 0], q3[0, 0])
    a4 = actions.clone()
    a4[0, 2] = 7  # a neighbour's action enters its state-action encoding
    q4, _ = critic(features, a4, positions, alive)
    assert not torch.allclose(q[0, 0], q4[0, 0])


def test_lone_agent_gets_finite_q():
    critic = NearestAttentionCritic(8, A, z=3, heads=2, attention_dim=8)
    alive = torch.tensor([[True, False, False]])
    q, _ = critic(torch.randn(1, 3, 8), torch.zeros(1, 3), torch.rand(1, 3, 2), alive)
    assert torch.isfinite(q).all()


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


def test_team_categorical_sums_over_agents_and_argmax():
    dist_cls = team_categorical(3)
    logits = torch.tensor([[0.0, 2.0, 0.0, 1.0, 0.0, 0.0]])  # 2 agents x 3 actions
    dist = dist_cls.from_logits(logits)
    actions = torch.tensor([[1, 0]])
    per_agent = torch.log_softmax(logits.reshape(1, 2, 3), -1)
    assert torch.allclose(dist.logp(actions), per_agent[0, 0, 1] + per_agent[0, 1, 0])
    assert dist.to_deterministic().sample().tolist() == [[1, 0]]


def test_model_config_rejects_unknown_and_bad_values():
    with pytest.raises(ConfigError, match="comunication"):
        parse_model_config({"comunication": "bigru"})
    with pytest.raises(ConfigError, match="agent_order"):
        parse_model_config({"agent_order": "random"})
    assert parse_model_config({"encoder": "paper", "fcnet_hiddens": [8]}).encoder == "paper"


def test_hilbert_order_is_a_continuous_curve():
    r, c = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    d = hilbert_index(r, c, bits=4).flatten()
    assert sorted(d.tolist()) == list(range(256))
    order = torch.argsort(d)
    steps = r.flatten()[order].diff().abs() + c.flatten()[order].diff().abs()
    assert torch.all(steps == 1)
    alive = torch.tensor([[True, False, True]])
    perm = sequence_order("index", torch.zeros(1, 3, 2), alive)
    assert perm.tolist() == [[0, 2, 1]]  # finished agents last


def hand_batch():
    return {
        PA_ADVANTAGES: torch.tensor([[1.0, -2.0]]),
        PA_VALUE_TARGETS: torch.tensor([[0.5, 1.5]]),
        PA_TD_TARGETS: torch.tensor([[2.0, -1.0]]),
    }


def test_ppo_loss_on_hand_built_batch():
    logits = torch.zeros(1, 2, 3)  # uniform policy
    q = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 0.0, 4.0]]])
    actions = torch.tensor([[2, 0]])
    mask = torch.tensor([[True, True]])
    out = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    # ratio 1 -> surrogate = advantage; critic on the taken actions' Q.
    assert out["policy_loss"].item() == pytest.approx(-(1.0 - 2.0) / 2)
    assert out["critic_loss"].item() == pytest.approx(((3.0 - 0.5) ** 2 + (0.0 - 1.5) ** 2) / 2)
    assert out["entropy"].item() == pytest.approx(np.log(3))
    # A masked agent drops out of every mean.
    half = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        torch.tensor([[True, False]]),
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    assert half["policy_loss"].item() == pytest.approx(-1.0)


def test_imitation_loss_on_hand_built_batch():
    probs = torch.tensor([[[0.5, 0.25, 0.25], [0.2, 0.3, 0.5]]])
    logits = torch.log(probs)
    batch = {**hand_batch(), PA_EXPERT_ACTIONS: torch.tensor([[1, 2]])}
    kwargs = {"loss": "ppo", "actor_weight": "advantage", "clip_param": 0.2}
    actions = torch.tensor([[0, 0]])
    q = torch.zeros(1, 2, 3)
    out = abmapper_losses(logits, logits, q, actions, batch, torch.tensor([[True, True]]), **kwargs)
    # Cross-entropy to the expert's action, averaged over the acting agents.
    assert out["imitation_loss"].item() == pytest.approx(-(np.log(0.25) + np.log(0.5)) / 2)
    assert out["expert_agreement"].item() == pytest.approx(0.5)  # agent 1's argmax is action 2
    half = abmapper_losses(
        logits, logits, q, actions, batch, torch.tensor([[False, True]]), **kwargs
    )
    assert half["imitation_loss"].item() == pytest.approx(-np.log(0.5))
    # An expert action the module masked out is floored, not infinite.
    masked = logits.clone()
    masked[0, 0, 1] = -1e9
    out = abmapper_losses(
        masked, masked, q, actions, batch, torch.tensor([[True, False]]), **kwargs
    )
    assert out["imitation_loss"].item() == pytest.approx(20.0)
    # Without labels there is no imitation term.
    assert "imitation_loss" not in abmapper_losses(
        logits, logits, q, actions, hand_batch(), torch.tensor([[True, True]]), **kwargs
    )


def test_ppo_clipping():
    old = torch.zeros(1, 1, 2)
    new = torch.tensor([[[2.0, 0.0]]])  # action 0 now much more likely
    batch = {k: v[:, :1] for k, v in hand_batch().items()}
    out = abmapper_losses(
        new,
        old,
        torch.zeros(1, 1, 2),
        torch.tensor([[0]]),
        batch,
        torch.tensor([[True]]),
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    assert out["policy_loss"].item() == pytest.approx(-1.2)  # min(r * 1, 1.2 * 1)


def test_actor_critic_losses_on_hand_built_batch():
    logits = torch.log(torch.tensor([[[0.5, 0.25, 0.25], [0.2, 0.3, 0.5]]]))
    q = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 1.0, 4.0]]])
    actions = torch.tensor([[0, 2]])
    mask = torch.tensor([[True, True]])
    logp = torch.log(torch.tensor([0.5, 0.5]))
    paper = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="actor_critic",
        actor_weight="target",
        clip_param=0.2,
    )
    assert paper["policy_loss"].item() == pytest.approx(-(logp[0] * 2.0 + logp[1] * -1.0) / 2)
    assert paper["critic_loss"].item() == pytest.approx(((1.0 - 2.0) ** 2 + (4.0 + 1.0) ** 2) / 2)
    base = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="actor_critic",
        actor_weight="advantage",
        clip_param=0.2,
    )
    v0 = 0.5 * 1 + 0.25 * 2 + 0.25 * 3
    v1 = 0.2 * 0 + 0.3 * 1 + 0.5 * 4
    expected = -(logp[0] * (1.0 - v0) + logp[1] * (4.0 - v1)) / 2
    assert base["policy_loss"].item() == pytest.approx(expected.item())


def test_per_agent_gae_by_hand():
    rewards = np.array([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0]], dtype=np.float32)
    values = np.array([[0.5, 0.2], [1.0, 0.4], [3.0, 0.8]], dtype=np.float32)
    terminal = np.array([[False, True], [False, False], [False, False]])
    g, lam = 0.9, 0.5
    adv = per_agent_gae(rewards, values, terminal, g, lam)
    # Agent 0 bootstraps from row 2; agent 1 ends with its first transition.
    d1 = 2.0 + g * 3.0 - 1.0
    d0 = 1.0 + g * 1.0 - 0.5
    assert adv[1, 0] == pytest.approx(d1)
    assert adv[0, 0] == pytest.approx(d0 + g * lam * d1)
    assert adv[0, 1] == pytest.approx(0.0 - 0.2)  # terminal: no bootstrap, no future terms
    assert adv[2].tolist() == [0.0, 0.0]


def test_soft_update_moves_target_by_tau():
    main, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    with torch.no_grad():
        main.weight.fill_(1.0)
        target.weight.fill_(0.0)
    soft_update([(main, target)], tau=0.001)
    assert torch.allclose(target.weight, torch.full_like(target.weight, 0.001))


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
