"""Fixtures that test files in several folders share: a Ray session and a real checkpoint.

Ray, torch and the algorithms are imported inside the fixtures, so that collecting the tests that
need none of them (the env core, the models) imports no Ray.
"""

import pytest

# Files the tests read, not tests: `--doctest-modules` would import (and so run) the script in
# tests/data that wrote the old checkpoint.
collect_ignore = ["data"]


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray for one test module, with the plugin registered; yields the `ray` module."""
    import ray
    import torch

    import rllib_abmapper

    torch.set_num_threads(1)
    # "local": a Ray of our own, even when another cluster runs on this machine.
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    # Tune pushes registered names to the cluster only once per process; re-register in case an
    # earlier session in this process already consumed them.
    rllib_abmapper.register()
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A real ABMapper checkpoint (tiny scenario, one iteration); Ray is shut down again after."""
    import ray
    import torch

    import rllib_abmapper
    from rllib_abmapper.algorithms.abmapper import ABMapperConfig

    torch.set_num_threads(1)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    # debug_tiny.yaml's settings with a smaller batch: one real iteration, then RLlib's save.
    config = (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=4)
        .training(
            actor_lr=3e-4,
            critic_lr=1e-3,
            train_batch_size_per_learner=256,
            minibatch_size=128,
            num_epochs=1,
        )
        .debugging(seed=1)
    )
    algo = config.build_algo()
    try:
        algo.train()
        path = algo.save(str(tmp_path_factory.mktemp("ckpt"))).checkpoint.path
    finally:
        algo.stop()
        ray.shutdown()
    return path
