"""`num_gpus_per_learner: 1` for every algorithm: the request always, training where a GPU is."""

from pathlib import Path

import pytest
import ray
import torch
from ray.tune.registry import get_trainable_cls

import rllib_abmapper
from rllib_abmapper import tuned_yaml

TUNED = Path(__file__).resolve().parents[2] / "tuned_examples"
METHODS = ["abmapper", "mapper", "mapper_attention", "mapper_bicnet"]


def tiny_experiment(method, **config):
    exp = tuned_yaml.load_experiments(str(TUNED / method / "debug_tiny.yaml"))[0]
    exp.config.update(config)
    return exp


@pytest.mark.parametrize("method", METHODS)
def test_a_gpu_learner_asks_tune_for_one_gpu(method):
    exp = tiny_experiment(method, num_gpus_per_learner=1)
    assert tuned_yaml.check_trials(exp, num_cpus=2).get("GPU") == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("method", METHODS)
def test_every_algorithm_trains_with_its_learner_on_the_gpu(method):
    torch.set_num_threads(1)
    exp = tiny_experiment(method, num_gpus_per_learner=1, num_env_runners=0)
    space = tuned_yaml.build_param_space(exp)
    config = get_trainable_cls(exp.run).get_default_config().update_from_dict(space)
    ray.init(address="local", num_cpus=2, num_gpus=1, include_dashboard=False)
    try:
        rllib_abmapper.register()
        algo = config.build_algo()
        try:
            result = algo.train()
            learner = algo.learner_group._learner
            devices = {p.device.type for p in learner.module.parameters()}
            assert devices == {"cuda"}
            assert result["num_env_steps_sampled_lifetime"] > 0
            stats = result["learners"]
            assert stats and all(torch.isfinite(torch.tensor(float(v))) for v in _numbers(stats))
        finally:
            algo.stop()
    finally:
        ray.shutdown()


def _numbers(tree):
    if isinstance(tree, dict):
        for v in tree.values():
            yield from _numbers(v)
    elif isinstance(tree, int | float):
        yield tree
