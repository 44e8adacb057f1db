"""Mapper and the two ablations: independence, evolution, who sees whom, and real RLlib training."""

import math

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rllib_abmapper.algorithms.mapper import (
    MapperAttentionConfig,
    MapperBicNetConfig,
    MapperConfig,
)
from rllib_abmapper.algorithms.mapper.evolution import (
    evolution_sources,
    replacement_probabilities,
)
from rllib_abmapper.algorithms.team.per_agent_targets import (
    PA_ADVANTAGES,
    PA_MASK,
    PA_VALUE_TARGETS,
)
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.models.per_agent import PerAgentActorCritic
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

SIX_AGENTS = {"scenario": "tiny", "num_agents": 6, "rewards": {"scale": 0.1}}


def team_spaces(env_config=SIX_AGENTS):
    env = TeamMAPFEnv(env_config)
    return env, {"team": (env.observation_spaces["team"], env.action_spaces["team"])}


def team_batch(env, rows=6, seed=0):
    """`rows` real team observations (one reset per row), as a torch batch `(B, N, ...)`."""
    obs = [env.reset(seed=seed + k)[0]["team"] for k in range(rows)]
    return {k: torch.from_numpy(np.stack([o[k] for o in obs])) for k in obs[0]}


def build_learner(config, env_config=SIX_AGENTS):
    _, spaces = team_spaces(env_config)
    return config.environment(env_config=env_config).build_learner(spaces=spaces)


def snapshot(params):
    return [p.detach().clone() for p in params]


# ------------------------------------------------------------------ independence


def test_gradient_step_on_agent_3_leaves_agent_5_unchanged():
    learner = build_learner(MapperConfig().training(lr=1e-2))
    module = learner.module["team"].unwrapped()
    env, _ = team_spaces()
    obs = team_batch(env)
    rows, n = obs["alive"].shape
    only_agent_3 = torch.zeros(rows, n, dtype=torch.bool)
    only_agent_3[:, 3] = True
    batch = {
        Columns.OBS: obs,
        Columns.ACTIONS: torch.randint(0, module.num_actions, (rows, n)),
        PA_ADVANTAGES: torch.randn(rows, n),
        PA_VALUE_TARGETS: torch.randn(rows, n),
        PA_MASK: only_agent_3,
    }
    params = module.evolved_parameters()
    assert params and all(p.shape[0] == n for p in params)
    before = snapshot(params)
    fwd = module.forward_train(batch)
    loss = learner.compute_loss_for_module(
        module_id="team", config=learner.config, batch=batch, fwd_out=fwd
    )
    learner.apply_gradients(learner.compute_gradients({"team": loss}))  # the real optimizer
    changed_3 = sum(not torch.equal(b[3], p[3]) for b, p in zip(before, params, strict=True))
    assert changed_3 == len(params)  # every layer of agent 3 learned
    for slot in (0, 1, 2, 4, 5):
        for b, p in zip(before, params, strict=True):
            assert torch.equal(b[slot], p[slot]), f"agent {slot} moved on agent 3's data"


def test_agent_logits_depend_only_on_own_observation():
    env, spaces = team_spaces()
    obs = team_batch(env, rows=2)
    module = MapperConfig().get_multi_rl_module_spec(spaces=spaces).build()["team"]
    base = module.actor_logits(obs)
    poked = {k: v.clone() for k, v in obs.items()}
    poked["grid"][:, 5] = torch.rand_like(poked["grid"][:, 5])
    after = module.actor_logits(poked)
    assert torch.equal(base[:, :5], after[:, :5])
    assert not torch.allclose(base[:, 5], after[:, 5])


def test_175_agents_with_the_paper_cnn_run_batched():
    # The Mapper CNN of the reference code, one per agent, for crowded III's 175 agents.
    net = PerAgentActorCritic(175, "paper", 5, 15, 5, 64, 9)
    grid, vector = torch.rand(2, 175, 5, 15, 15), torch.rand(2, 175, 5)
    logits, values = net(grid, vector)
    assert logits.shape == (2, 175, 9) and values.shape == (2, 175)
    (logits.sum() + values.sum()).backward()
    conv = net.encoder.trunk[0]
    assert conv.weight.shape == (175, 32, 5, 3, 3)
    assert conv.weight.grad.abs().sum(dim=(1, 2, 3, 4)).gt(0).all()  # every agent trained


# ------------------------------------------------------------------ evolution


def test_replacement_probabilities_follow_the_formula():
    r = np.array([10.0, 4.0, 0.0, 10.0, 7.0])
    p = replacement_probabilities(r)
    expected = 1 - np.exp(-2 * (10.0 - r) / 10.0)
    np.testing.assert_allclose(p, expected)
    assert p[0] == 0.0 and p[3] == 0.0
    assert p[2] == pytest.approx(1 - math.exp(-2))  # the worst: ~0.865
    assert not replacement_probabilities(np.full(4, 3.0)).any()  # all tied: nobody moves


def test_evolution_draws_match_the_probabilities_and_spare_the_best():
    returns = np.array([-3.0, 5.0, 1.0, -1.0, 4.9, 2.0])
    p = replacement_probabilities(returns)
    rng = np.random.default_rng(1234)
    draws = 20_000
    replaced = np.zeros(returns.size)
    for _ in range(draws):
        src = evolution_sources(returns, rng)
        assert src[1] == 1  # the best keeps its own weights
        assert set(src[src != np.arange(returns.size)]) <= {1}  # only the best is copied
        replaced += src != np.arange(returns.size)
    freq = replaced / draws
    # Binomial standard error per agent; 5 sigma makes a false alarm ~1e-6 per agent.
    tolerance = 5 * np.sqrt(p * (1 - p) / draws) + 1e-12
    assert np.all(np.abs(freq - p) <= tolerance), (freq, p)
    assert freq[1] == 0.0


def test_learner_evolution_copies_weights_and_adam_moments_of_the_best():
    learner = build_learner(MapperConfig().training(evolution_interval=3).debugging(seed=7))
    module = learner.module["team"].unwrapped()
    params = module.evolved_parameters()
    optimizer = learner.get_optimizers_for_module("team")[0][1]
    for p in params:  # give every agent distinct Adam moments
        p.grad = torch.randn_like(p)
    optimizer.step()
    returns = np.array([0.0, 1.0, -5.0, 9.0, 2.0, 8.0])
    learner._episode_returns.returns = returns.copy()
    learner._episode_returns.episodes = 2
    assert learner.evolve_if_due() is None  # 2 < 3 episodes: not yet
    learner._episode_returns.episodes = 3
    weights, moments = snapshot(params), snapshot(optimizer.state[params[0]].values())
    sources = learner.evolve_if_due()
    np.testing.assert_array_equal(
        sources, evolution_sources(returns, np.random.default_rng([7, 0]))
    )  # seeded by config.seed and the round
    assert sources[3] == 3
    for i, s in enumerate(sources):
        for w, p in zip(weights, params, strict=True):
            assert torch.equal(p[i], w[s])
    for m, now in zip(moments, optimizer.state[params[0]].values(), strict=True):
        if m.ndim:  # Adam's step counter is one scalar per tensor, shared by the agents
            assert torch.equal(now, m[torch.as_tensor(sources)])
    assert learner._episode_returns.episodes == 0  # a new interval starts
    # The evolution's round and running interval travel with the Learner's checkpoint state.
    restored = build_learner(MapperConfig().training(evolution_interval=3).debugging(seed=7))
    restored.set_state(learner.get_state())
    assert restored._evolution_round == 1
    assert torch.equal(restored.module["team"].unwrapped().evolved_parameters()[0], params[0])


# ------------------------------------------------------------------ ablations: who sees whom


def nearest_other(positions, j):
    d = torch.cdist(positions[0].float(), positions[0].float())[j]
    d[j] = math.inf
    return int(torch.argmin(d))


def test_mapper_attention_critic_sees_neighbours_actor_does_not():
    learner = build_learner(MapperAttentionConfig())
    module = learner.module["team"].unwrapped()
    env, _ = team_spaces()
    obs = team_batch(env, rows=1)
    actions = torch.randint(0, module.num_actions, obs["alive"].shape)
    j = 0
    i = nearest_other(obs["positions"], j)
    poked = {k: v.clone() for k, v in obs.items()}
    poked["grid"][:, i] = torch.rand_like(poked["grid"][:, i])
    poked["vector"][:, i] = torch.rand_like(poked["vector"][:, i])
    with torch.no_grad():
        assert torch.equal(module.actor_logits(obs)[:, j], module.actor_logits(poked)[:, j])
        q, q_poked = module.q_values(obs, actions), module.q_values(poked, actions)
    assert not torch.allclose(q[:, j], q_poked[:, j])  # the critic attends to neighbour i
    assert not hasattr(module, "bicnet")  # no communication in the actor
    names = [name for name, _ in learner.get_optimizers_for_module("team")]
    assert sorted(names) == ["actor", "critic"]


def test_mapper_bicnet_actor_is_coupled_across_agents():
    learner = build_learner(MapperBicNetConfig())
    module = learner.module["team"].unwrapped()
    env, _ = team_spaces()
    obs = team_batch(env, rows=1)
    actions = torch.zeros(obs["alive"].shape, dtype=torch.long)
    poked = {k: v.clone() for k, v in obs.items()}
    poked["grid"][:, 5] = torch.rand_like(poked["grid"][:, 5])
    with torch.no_grad():
        base, after = module.actor_logits(obs), module.actor_logits(poked)
        q, q_after = module.q_values(obs, actions), module.q_values(poked, actions)
    for j in range(5):  # every other agent's policy and value react to agent 5
        assert not torch.allclose(base[:, j], after[:, j])
        assert not torch.allclose(q[:, j], q_after[:, j])
    assert not hasattr(module, "critic")  # no attention critic
    optimizers = learner.get_optimizers_for_module("team")
    assert len(optimizers) == 1
    optim = optimizers[0][1]
    assert optim.param_groups[0]["lr"] == pytest.approx(4e-5)
    trained = {id(p) for g in optim.param_groups for p in g["params"]}
    assert {id(p) for p in module.q_head.parameters()} <= trained
    assert {id(p) for p in module.bicnet.parameters()} <= trained


# ------------------------------------------------------------------ config errors


def test_bad_settings_are_rejected_with_the_field():
    with pytest.raises(ConfigError, match="evolution_interval"):
        MapperConfig().training(evolution_interval=0).validate()
    with pytest.raises(ConfigError, match="grad_clip_by"):
        MapperConfig().training(grad_clip=1.0, grad_clip_by="global_norm").validate()
    with pytest.raises(ConfigError, match="communication"):
        MapperAttentionConfig().rl_module(model_config={"communication": "bigru"}).validate()
    with pytest.raises(ConfigError, match="bigru, bilstm"):
        MapperBicNetConfig().rl_module(model_config={"communication": "none"}).validate()
    with pytest.raises(ConfigError, match="encoder"):
        MapperConfig().rl_module(model_config={"encoder": "huge"}).validate()
    with pytest.raises(ConfigError, match=r"loss: 'a3c' is not one of \('actor_critic', 'ppo'\)"):
        MapperConfig().training(loss="a3c").validate()


def test_mapper_ppo_loss_is_a2c_at_ratio_one_and_clips_per_agent():
    from rllib_abmapper.algorithms.mapper.mapper_learner import a2c_losses

    gen = torch.Generator().manual_seed(0)
    b, n, a = 6, 3, 9
    old = torch.randn(b, n, a, generator=gen)
    actions = torch.randint(0, a, (b, n), generator=gen)
    adv = torch.randn(b, n, generator=gen).abs()  # positive: a large ratio is clipped
    values, targets = torch.zeros(b, n), torch.zeros(b, n)
    mask = torch.ones(b, n, dtype=torch.bool)

    def policy_grad(logits, **kw):
        logits = logits.clone().requires_grad_(True)
        a2c_losses(logits, values, actions, adv, targets, mask, **kw)[
            "policy_loss"
        ].sum().backward()
        return logits.grad

    # On the sampling policy PPO's gradient is the policy gradient (A2C's).
    assert torch.allclose(policy_grad(old, old_logits=old), policy_grad(old), atol=1e-6)
    # Agent 1's taken actions made far likelier: its ratio is past 1 + clip, no gradient; the
    # other agents' gradients are untouched.
    pushed = old.clone()
    pushed[:, 1].scatter_add_(-1, actions[:, 1:2], torch.full((b, 1), 5.0))
    grad = policy_grad(pushed, old_logits=old, clip_param=0.2)
    assert torch.all(grad[:, 1] == 0)
    assert torch.allclose(grad[:, [0, 2]], policy_grad(old)[:, [0, 2]], atol=1e-6)


# ------------------------------------------------------------------ real RLlib training


@pytest.mark.slow
@pytest.mark.parametrize("config_cls", [MapperConfig, MapperAttentionConfig, MapperBicNetConfig])
def test_training_iterations_run_through_rllib(ray_session, config_cls):
    cfg = (
        config_cls()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=4)
        .training(train_batch_size_per_learner=256)
        .debugging(seed=3)
    )
    evolves = config_cls is not MapperBicNetConfig
    if evolves:
        cfg = cfg.training(evolution_interval=10)
    if config_cls is not MapperConfig:
        cfg = cfg.training(minibatch_size=128, num_epochs=1)
    algo = cfg.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
        learners = result["learners"]
        team = learners["team"]
        losses = [k for k in ("policy_loss", "vf_loss", "critic_loss") if k in team]
        assert losses and all(math.isfinite(float(team[k])) for k in losses)
        assert "success_rate" in result["env_runners"]
        if evolves:  # tiny episodes are short: 2 x 256 steps hold well over 10 episodes
            assert learners["evolution_rounds"] >= 1
        # The EnvRunner acts with the weights the Learner has after its update (and evolution).
        learner_module = algo.learner_group._learner.module["team"].unwrapped()
        runner_state = algo.env_runner.module["team"].get_state()
        for name, value in learner_module.get_state(inference_only=True).items():
            assert np.array_equal(np.asarray(runner_state[name]), np.asarray(value)), name
    finally:
        algo.stop()


@pytest.mark.parametrize("config_cls", [MapperConfig, MapperAttentionConfig, MapperBicNetConfig])
def test_every_method_masks_moves_into_occupied_cells_in_acting_and_training(config_cls):
    from rllib_abmapper.env.grid_map import action_deltas

    config = config_cls().rl_module(model_config={"mask_blocked_moves": "occupied"})
    module = build_learner(config).module["team"].unwrapped()
    env, _ = team_spaces()
    obs = team_batch(env, rows=2)
    obs["grid"][:, :, :3] = 0.0  # nothing around anyone ...
    r = obs["grid"].shape[-1] // 2
    d = action_deltas(8)
    obs["grid"][:, 0, 2, r + d[1, 0], r + d[1, 1]] = 1.0  # ... but an obstacle on agent 0's move 1
    with torch.no_grad():
        acting = torch.softmax(module.actor_logits(obs), -1)
        trained = module.forward_train({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS]
    trained = torch.softmax(trained.reshape(acting.shape), -1)
    for probs in (acting, trained):
        assert torch.all(probs[:, 0, 1] == 0) and torch.all(probs[:, 0, [0, 2]] > 0)
        assert torch.all(probs[:, 1:] > 0)


def train_16_iterations_from_random_play(algo):
    """Trains 16 iterations; asserts random play first (< 0.3) and >= 0.45 success at the end."""
    try:
        first = algo.train()["env_runners"]["success_rate"]
        for _ in range(15):
            result = algo.train()
    finally:
        algo.stop()
    assert first < 0.3
    assert result["env_runners"]["success_rate"] >= 0.45, result["env_runners"]["success_rate"]
    return result


@pytest.mark.slow
def test_mapper_bicnet_leaves_random_play_on_tiny_at_the_tuned_learning_rate(ray_session):
    # Issue 15: at the paper's lr 4e-5 Mapper + BicNet stays at random play on tiny for 16
    # iterations (success 0.15, entropy 2.195 -> 2.193 of the uniform 2.197); at 3e-4 (the
    # tuned YAMLs) success went 0.15 -> 0.80 and the entropy to 1.33, seed 1 (docs/results.md).
    # 0.45 is 3x the random-play floor (0.11-0.18).
    cfg = (
        MapperBicNetConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=4)
        .training(lr=3e-4, train_batch_size_per_learner=1024, minibatch_size=256, num_epochs=4)
        .rl_module(
            model_config={"communication": "bigru", "agent_order": "index", "encoder": "light"}
        )
        .debugging(seed=1)
    )
    result = train_16_iterations_from_random_play(cfg.build_algo())
    assert float(result["learners"]["team"]["entropy"]) < 2.0  # the policy left uniform


@pytest.mark.slow
@pytest.mark.parametrize("method", ["mapper", "mapper_attention"])
def test_independent_actors_leave_random_play_on_tiny_from_their_tuned_yaml(ray_session, method):
    # Issue 15: with the paper's learners (A2C at lr 3e-4, one pass) Mapper stayed at 0.16 on
    # tiny after 16 iterations; with the equal-tuning search's winners (PPO-clip, 4 passes,
    # minibatch 128, lr about 1e-3, rewards x 0.05), kept in debug_tiny.yaml, seed 1 went
    # 0.15 -> 0.94 (Mapper) and 0.16 -> 0.95 (+ attention). 0.45 is 3x the random-play floor.
    from ray.tune.registry import get_trainable_cls

    from rllib_abmapper import tuned_yaml
    from rllib_abmapper.comparison import default_tuned_dir

    exp = tuned_yaml.load_experiments(default_tuned_dir() / method / "debug_tiny.yaml")[0]
    space = tuned_yaml.build_param_space(exp)
    config = get_trainable_cls(exp.run).get_default_config().update_from_dict(space)
    train_16_iterations_from_random_play(config.build_algo())
