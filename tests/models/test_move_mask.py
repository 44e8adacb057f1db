"""The move mask on real observations: it zeroes exactly the moves the world's rules make fail,
under the world's diagonal-corner rule, which the algorithm configs hand to the module."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from module_helpers import make_module

from rllib_abmapper.algorithms.abmapper.abmapper import ABMapperConfig
from rllib_abmapper.algorithms.mapper.mapper import MapperConfig
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.models.move_mask import build_move_mask


def masked_and_failing(corners_world: str, corners_mask: str, map_seed: int):
    """(moves the mask zeroes, moves whose target the neighbour table refuses), `(N, A)` each."""
    world = GridWorld(
        {"scenario": "crowded_1", "map_seed": map_seed, "diagonal_corners": corners_world}
    )
    grid, _ = world.reset(seed=map_seed)  # step 0: channel 0 holds only walls and off-map
    mask = build_move_mask("static", grid.shape[1], grid.shape[-1], world.num_actions, corners_mask)
    blocked = mask.blocked(torch.from_numpy(grid)[None])[0].numpy()
    refused = world.neighbours[world.cells] < 0
    refused[:, 0] = False
    return blocked, refused


@pytest.mark.parametrize("corners", ["cut", "forbid"])
def test_mask_zeroes_exactly_the_moves_the_rule_refuses(corners):
    for map_seed in range(3):
        blocked, refused = masked_and_failing(corners, corners, map_seed)
        np.testing.assert_array_equal(blocked, refused)
        assert refused[:, 5:].any()  # crowded I has walls beside some agents' diagonals


def test_a_cut_mask_in_a_forbid_world_leaves_corner_moves_open():
    blocked, refused = masked_and_failing("forbid", "cut", 0)
    assert not (blocked & ~refused).any()  # never masks a move that could succeed
    assert (refused & ~blocked).any()  # but misses the corner diagonals


def test_module_reads_diagonal_corners_and_refuses_other_values():
    assert make_module(
        2, mask_blocked_moves="static", diagonal_corners="forbid"
    ).move_mask.forbid_corners
    assert not make_module(2, mask_blocked_moves="static").move_mask.forbid_corners
    with pytest.raises(ConfigError, match="diagonal_corners"):
        make_module(2, diagonal_corners="squeeze")


@pytest.mark.parametrize("config_cls", [ABMapperConfig, MapperConfig])
def test_algorithm_configs_hand_the_env_rule_to_the_module(config_cls):
    def model_config(env_config, model=None):
        config = config_cls().environment("abmapper_team", env_config=env_config)
        config = config.rl_module(model_config=model or {})
        config.validate()
        return config._model_config

    tiny = {"scenario": "tiny"}
    assert model_config({**tiny, "diagonal_corners": "forbid"})["diagonal_corners"] == "forbid"
    assert "diagonal_corners" not in model_config(tiny)  # the paper's rule stays implicit
    chosen = model_config({**tiny, "diagonal_corners": "forbid"}, {"diagonal_corners": "cut"})
    assert chosen["diagonal_corners"] == "cut"  # the user's own choice is kept
