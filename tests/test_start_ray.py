"""`cluster.start_ray`: the one Ray start-up of `abmapper train` and `abmapper compare`."""

import ray
import torch

from rllib_abmapper.cluster import start_ray


@ray.remote(num_cpus=0)
def _trainable_name_in_a_worker(name: str) -> str:
    from ray.tune.registry import get_trainable_cls

    return get_trainable_cls(name).__name__


def test_start_ray_starts_a_local_ray_with_the_cpus_asked_and_the_plugin_registered():
    assert not ray.is_initialized()
    try:
        start_ray(None, num_cpus=1, runtime_env={"env_vars": {"ABMAPPER_TEST": "1"}})
        assert ray.cluster_resources().get("CPU") == 1.0
        # The driver leaves the cores to the trials.
        assert torch.get_num_threads() == 1
        # Registered after ray.init, so a worker finds the plugin's algorithms too.
        assert ray.get(_trainable_name_in_a_worker.remote("ABMapper")) == "ABMapper"
    finally:
        ray.shutdown()
