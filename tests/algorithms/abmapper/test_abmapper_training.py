"""AB-Mapper through real RLlib: EnvRunners, Learner, connectors; and a learning test."""

import pytest
import torch

from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.env.config import ConfigError

pytestmark = pytest.mark.slow


def tiny_config(seed=1):
    return (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=4)
        .training(
            actor_lr=3e-4,
            critic_lr=1e-3,
            train_batch_size_per_learner=1024,
            minibatch_size=256,
            num_epochs=4,
        )
        .debugging(seed=seed)
    )


def test_learns_tiny_scenario(ray_session):
    # Measured with seeds 1-3 on 2 cores: success over the last 100 episodes goes from
    # 0.11-0.18 (random-like) to 0.90-0.94 after 16 iterations (about 55 s); 0.6 leaves margin.
    algo = tiny_config().build_algo()
    try:
        first = algo.train()["env_runners"]["success_rate"]
        for _ in range(15):
            result = algo.train()
        env = result["env_runners"]
        learner = result["learners"]["team"]
        assert first < 0.35
        assert env["success_rate"] >= 0.6, env["success_rate"]
        assert 0.0 < learner["active_agent_fraction"] <= 1.0
        for key in ("collision_rate", "extra_time", "makespan"):
            assert key in env  # the MAPF metrics reach RLlib's results
    finally:
        algo.stop()


def test_learns_lifelong_tasks_on_tiny(ray_session):
    # Lifelong episodes through RLlib: every episode is truncated at the horizon, robots never
    # finish, and results carry the throughput. Sampling is not bit-reproducible run to run even
    # with a seed, and iteration 10 sits on the steep part of the curve: 0.064-0.120 over eight
    # runs (two below 0.08, on this code and on the code before this change alike). After 14
    # iterations five runs gave 0.166-0.337 (random play: 0.037, LRA* 0.79), so 14 iterations and
    # 3x random play.
    env = {"scenario": "tiny", "rewards": {"scale": 0.1}, "tasks": "lifelong", "horizon": 64}
    algo = tiny_config().environment(env_config=env).build_algo()
    try:
        runs = [algo.train()["env_runners"] for _ in range(14)]
    finally:
        algo.stop()
    first, last = runs[0], runs[-1]
    assert first["episode_len_mean"] == last["episode_len_mean"] == 64
    assert "success_rate" not in last  # a one-shot metric
    assert first["throughput"] < 0.06 and last["throughput"] >= 0.11, (first, last)
    assert last["goals_per_agent"] == pytest.approx(64 * last["throughput"] / 4)


def test_imitation_of_lra_star_speeds_up_learning(ray_session):
    # Measured with seeds 1-3 on 2 cores: after 6 iterations success over the last 100 episodes
    # is 0.40-0.50 with the imitation term, 0.15-0.21 without it (RL alone needs about 16
    # iterations, test above); agreement with the expert rises from 0.13-0.29 to 0.51-0.57.
    env = {"scenario": "tiny", "rewards": {"scale": 0.1}, "expert_actions": True}
    cfg = (
        tiny_config().environment(env_config=env).training(imitation_coeff=[[0, 2.0], [2048, 0.5]])
    )
    algo = cfg.build_algo()
    try:
        coeffs, agreement = [], []
        for _ in range(6):
            result = algo.train()
            learner = result["learners"]["team"]
            coeffs.append(float(learner["curr_imitation_coeff"]))
            agreement.append(float(learner["expert_agreement"]))
    finally:
        algo.stop()
    assert coeffs[:3] == pytest.approx([1.25, 0.5, 0.5])  # the schedule follows env steps
    assert agreement[-1] > agreement[0] and agreement[-1] >= 0.45, agreement
    assert result["env_runners"]["success_rate"] >= 0.3, result["env_runners"]["success_rate"]


def test_target_critic_moves_by_tau_per_gradient_step(ray_session):
    cfg = tiny_config().training(
        train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1, tau=0.25
    )
    algo = cfg.build_algo()
    try:
        algo.train()
        learner = algo.learner_group._learner
        module = learner.module["team"].unwrapped()
        target_before = [p.detach().clone() for p in module._target_critic.parameters()]
        for p in module.parameters():
            p.grad = None  # the optimizers skip parameters without gradients: main stays put
        main = [p.detach().clone() for p in module.critic.parameters()]
        learner.apply_gradients({})  # one gradient step of the real learner
        for tb, ta, m in zip(target_before, module._target_critic.parameters(), main, strict=True):
            assert torch.allclose(ta, 0.75 * tb + 0.25 * m, atol=1e-6)
        # EnvRunners carry the actor only.
        assert not hasattr(algo.env_runner.module["team"], "critic")
    finally:
        algo.stop()


def test_paper_actor_critic_loss_trains(ray_session):
    cfg = tiny_config().training(
        loss="actor_critic",
        actor_weight="target",
        train_batch_size_per_learner=256,
        minibatch_size=128,
        num_epochs=1,
    )
    algo = cfg.build_algo()
    try:
        learner = algo.train()["learners"]["team"]
        assert torch.isfinite(torch.tensor(float(learner["critic_loss"])))
        assert "mean_actor_weight" in learner
    finally:
        algo.stop()


def test_bad_algorithm_settings_are_rejected():
    with pytest.raises(ConfigError, match="loss"):
        ABMapperConfig().training(loss="sac").validate()
    with pytest.raises(ConfigError, match="num_agent"):
        ABMapperConfig().environment(env_config={"num_agent": 3}).validate()
    with pytest.raises(ConfigError, match="tau"):
        ABMapperConfig().training(tau=2.0).validate()


@pytest.mark.parametrize("bad", [-0.1, [[100, 1.0]], [[0, 1.0], [0, 0.0]], [[0, -1.0]], "on"])
def test_bad_imitation_coeffs_are_rejected(bad):
    cfg = tiny_config().environment(env_config={"scenario": "tiny", "expert_actions": True})
    with pytest.raises(ConfigError, match="imitation_coeff: must be a number >= 0 or a schedule"):
        cfg.training(imitation_coeff=bad).validate()


def test_imitation_needs_expert_labels_from_the_env():
    with pytest.raises(ConfigError, match=r"imitation_coeff needs .*env_config.expert_actions"):
        tiny_config().training(imitation_coeff=0.5).validate()
    labelled = {"scenario": "tiny", "expert_actions": True}
    tiny_config().environment(env_config=labelled).training(imitation_coeff=0.5).validate()
    # An annealed schedule that ends at 0 is valid; 0 alone switches the term off.
    tiny_config().environment(env_config=labelled).training(
        imitation_coeff=[[0, 1.0], [5000, 0.0]]
    ).validate()
    tiny_config().training(imitation_coeff=0.0).validate()


def test_learning_rate_schedules_follow_env_steps(ray_session):
    cfg = tiny_config().training(
        actor_lr=[[0, 1e-3], [512, 1e-5]],
        critic_lr=[[0, 2e-3], [512, 2e-5]],
        train_batch_size_per_learner=256,
        minibatch_size=128,
        num_epochs=1,
    )
    algo = cfg.build_algo()
    try:
        learner = algo.learner_group._learner
        seen = []
        for _ in range(3):
            algo.train()
            seen.append(
                [
                    learner.get_optimizer("team", n).param_groups[0]["lr"]
                    for n in ("actor", "critic")
                ]
            )
    finally:
        algo.stop()
    assert seen[0] == pytest.approx([5.05e-4, 1.01e-3])  # halfway after 256 of 512 steps
    assert seen[-1] == pytest.approx([1e-5, 2e-5])  # then held at the last value


@pytest.mark.parametrize(
    "bad", [0.0, [[100, 1e-3]], [[0, 1e-3], [0, 1e-4]], [[0, -1e-3]], [[0, 1e-3, 5]], "fast"]
)
def test_bad_learning_rates_are_rejected(bad):
    with pytest.raises(ConfigError, match="actor_lr: must be a positive number or a schedule"):
        tiny_config().training(actor_lr=bad).validate()
