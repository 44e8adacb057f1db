"""A tiny ABMapper RL module and team observations for it, shared by the module and model tests."""

import gymnasium as gym
import numpy as np
import torch

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule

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
