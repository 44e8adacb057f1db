"""Writes one-iteration ABMapper and Mapper checkpoints with main's code (fixture for the move)."""

import sys
from pathlib import Path

import ray
import torch

import rllib_abmapper
from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.algorithms.mapper import MapperConfig

torch.set_num_threads(1)
out = Path(sys.argv[1])
ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
rllib_abmapper.register()
small = {
    "encoder": "light",
    "critic_encoder": "light",
    "hidden": 8,
    "rnn_hidden": 4,
    "attention_dim": 8,
    "attention_heads": 1,
}
configs = {  # Mapper: 1.2 MB, left out of the fixture (its module and learner did not move)
    "abmapper": ABMapperConfig().rl_module(model_config=small),
    "mapper": MapperConfig().rl_module(model_config={"encoder": "light", "hidden": 8}),
}
for name, config in configs.items():
    config = (
        config.environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)
        .training(train_batch_size_per_learner=64, minibatch_size=64, num_epochs=1)
        .debugging(seed=1)
    )
    algo = config.build_algo()
    algo.train()
    print(name, algo.save(str((out / name).resolve())).checkpoint.path)
    algo.stop()
ray.shutdown()
