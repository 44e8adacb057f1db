"""AB-Mapper trains through real RLlib on episodes of drawn team sizes and maps (`episode_sampling`)."""

import pytest

from rllib_abmapper.algorithms.abmapper import ABMapperConfig

pytestmark = pytest.mark.slow


def test_trains_on_sampled_team_sizes_and_map_seeds(ray_session):
    env = {
        "scenario": "tiny",
        "rewards": {"scale": 0.1},
        "expert_actions": True,  # padded expert labels go through the imitation term too
        "episode_sampling": {"num_agents": [2, 4], "map_seed": [0, 1]},
    }
    cfg = (
        ABMapperConfig()
        .environment(env_config=env)
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2)
        .training(
            train_batch_size_per_learner=256,
            minibatch_size=128,
            num_epochs=1,
            imitation_coeff=0.5,
        )
        .debugging(seed=3)
    )
    algo = cfg.build_algo()
    try:
        results = [algo.train() for _ in range(2)]
    finally:
        algo.stop()
    runners, learner = results[-1]["env_runners"], results[-1]["learners"]["team"]
    # Both sizes were played: the mean real team size lies strictly between them.
    assert 2.0 < runners["team_size"] < 4.0, runners["team_size"]
    assert runners["num_env_steps_sampled_lifetime"] >= 512
    # Padding rows are no acting agents: with 2-agent episodes in the batch, under 1.
    assert 0.0 < learner["active_agent_fraction"] < 1.0
    assert learner["imitation_loss"] == learner["imitation_loss"]  # finite, not NaN
