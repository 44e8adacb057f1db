"""`learner_threads`: torch threads during the Learner's update only (1, N, or what Ray reserved)."""

import pytest
import torch

from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.algorithms.team.learner_threads import resolve_learner_threads, torch_threads
from rllib_abmapper.env.config import ConfigError


@pytest.mark.parametrize("bad", [0, -1, "two", 1.5, True, None])
def test_a_bad_thread_count_names_the_key(bad):
    with pytest.raises(ConfigError) as err:
        ABMapperConfig().training(learner_threads=bad).validate()
    msg = str(err.value)
    assert "learner_threads: must be 'auto' or an int >= 1" in msg and "\n" not in msg, msg


@pytest.mark.parametrize(
    ("settings", "threads"),
    [
        ({}, 1),  # RLlib's defaults reserve one CPU for the trial's process
        ({"num_cpus_for_main_process": 2}, 2),
        ({"num_cpus_per_learner": 2}, 2),  # a local Learner: the larger of the two
        ({"num_learners": 1, "num_cpus_per_learner": 3, "num_cpus_for_main_process": 2}, 3),
        ({"num_learners": 2}, 1),  # remote Learners: RLlib's "auto", one CPU each
    ],
)
def test_auto_is_the_cpus_ray_reserves_for_the_learners_process(settings, threads):
    config = ABMapperConfig().update_from_dict({**settings, "learner_threads": "auto"})
    assert resolve_learner_threads(config) == threads


@pytest.mark.parametrize(
    ("settings", "threads"),
    [({}, 1), ({"num_cpus_for_main_process": 2}, 1), ({"learner_threads": 4}, 4)],
)
def test_the_default_is_one_thread_and_a_number_is_taken_as_it_is(settings, threads):
    config = ABMapperConfig().update_from_dict(settings)
    assert resolve_learner_threads(config) == threads


def test_torch_threads_restores_the_count_after_an_error():
    torch.set_num_threads(1)
    with pytest.raises(RuntimeError), torch_threads(2):
        assert torch.get_num_threads() == 2
        raise RuntimeError("in the update")
    assert torch.get_num_threads() == 1


@pytest.mark.slow
def test_the_update_runs_on_learner_threads_and_sampling_on_one(ray_session):
    cfg = (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2)
        .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
        .update_from_dict({"learner_threads": 2})
    )
    algo = cfg.build_algo()
    seen = {"learner": set(), "sampling": set()}
    try:
        learner_module = algo.learner_group._learner.module["team"].unwrapped()
        runner_module = algo.env_runner.module["team"].unwrapped()
        for where, module in (("learner", learner_module), ("sampling", runner_module)):
            module.actor_encoder.register_forward_hook(
                lambda mod, args, out, where=where: seen[where].add(torch.get_num_threads())
            )
        algo.train()
        assert seen == {"learner": {2}, "sampling": {1}}, seen
        assert torch.get_num_threads() == 1
    finally:
        algo.stop()
