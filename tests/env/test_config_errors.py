"""Every bad input fails early with an error that names the field at fault."""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import make_world
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.config import ConfigError, EnvConfig, make_env_config
from rllib_abmapper.env.grid_world import GridWorld


def raises_naming(field: str, config: dict) -> str:
    with pytest.raises(ConfigError) as info:
        GridWorld(config)
    message = str(info.value)
    assert field in message, message
    return message


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_defaults_and_presets_are_valid():
    cfg = make_env_config(None)
    assert isinstance(cfg, EnvConfig) and cfg.scenario == "crowded_1"
    assert make_env_config(cfg) is cfg
    assert make_env_config({"scenario": "tiny", "num_agents": 3}).num_agents == 3


def test_unknown_key_with_a_did_you_mean_hint():
    message = raises_naming("num_agent", {"scenario": "tiny", "num_agent": 3})
    assert "unknown key" in message
    assert "did you mean 'num_agents'" in message


def test_unknown_reward_key_with_a_hint():
    message = raises_naming("rewards.gaol", {"scenario": "tiny", "rewards": {"gaol": 1.0}})
    assert "did you mean 'goal'" in message


def test_unknown_key_without_a_close_match_lists_the_allowed_keys():
    message = raises_naming("zzzzqqq", {"scenario": "tiny", "zzzzqqq": 1})
    assert "num_agents" in message and "obs_radius" in message


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("num_agents", "many"),
        ("num_agents", 2.5),
        ("obs_radius", [7]),
        ("seed", "zero"),
        ("budget_factor", "four"),
        ("flatten_observations", "maybe"),
        ("map_ascii", 3),
        ("rewards", 1.0),
    ],
)
def test_wrong_type_names_the_field(field, value):
    raises_naming(f"env_config.{field}", {"scenario": "tiny", field: value})


def test_wrong_reward_type_names_the_nested_field():
    raises_naming("env_config.rewards.goal", {"scenario": "tiny", "rewards": {"goal": "lots"}})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("num_agents", 0),
        ("map_height", 1),
        ("map_width", 2000),
        ("obstacle_density", 0.6),
        ("obstacle_density", -0.1),
        ("num_dynamic_obstacles", -1),
        ("blind_obstacle_fraction", 1.5),
        ("obstacle_patience", -1),
        ("obstacle_agitation", -0.5),
        ("connectivity", 6),
        ("obs_radius", 0),
        ("obs_radius", 2),
        ("obs_radius", 16),
        ("trail_length", -1),
        ("trail_length", 9),
        ("guidance_length", 2),
        ("guidance_length", 31),
        ("start_placement", "corner"),
        ("goal_range", 0),
        ("centre_fraction", 0.0),
        ("centre_fraction", 1.5),
        ("budget_factor", 0.0),
        ("done_fraction", 0.0),
        ("done_fraction", 1.01),
        ("finished_agents", "explode"),
        ("z_neighbours", 0),
        ("team_reward", "max"),
        ("diagonal_corners", "squeeze"),
        ("maze_loop_fraction", 1.5),
        ("maze_loop_fraction", -0.1),
        ("room_size", 1),
        ("doors_per_wall", 0),
    ],
)
def test_out_of_range_values_name_the_field(field, value):
    message = raises_naming(f"env_config.{field}", {"scenario": "tiny", field: value})
    assert repr(value) in message  # and show what was given


@pytest.mark.parametrize(
    ("field", "value"), [("off_route_lambda", -0.1), ("scale", 0.0), ("scale", -1.0)]
)
def test_out_of_range_rewards_name_the_field(field, value):
    raises_naming(f"env_config.rewards.{field}", {"scenario": "tiny", "rewards": {field: value}})


def test_unknown_scenario_lists_the_presets():
    message = raises_naming("scenario", {"scenario": "crowded_9"})
    assert "crowded_9" in message and "crowded_1" in message and "tiny" in message


def test_unknown_map_generator():
    message = raises_naming(
        "env_config.map_generator", {"scenario": "tiny", "map_generator": "cave"}
    )
    assert all(name in message for name in ("warehouse", "random", "empty", "maze", "rooms"))


def test_rooms_larger_than_the_map_name_room_size_and_its_range():
    message = raises_naming(
        "room_size",
        {"map_generator": "rooms", "map_height": 32, "map_width": 20, "room_size": 31},
    )
    assert "from 2 to 30 on a 32 x 20 map, got 31" in message and "\n" not in message


def test_observation_not_in_the_allowed_values():
    message = raises_naming("env_config.observation", {"scenario": "tiny", "observation": "pixels"})
    assert "default" in message and "reference" in message


def test_map_file_and_map_ascii_together(tmp_path):
    path = tmp_path / "m.txt"
    path.write_text("A.a\n")
    message = raises_naming(
        "map_file", {"map_file": str(path), "map_ascii": "A.a", "num_agents": 1}
    )
    assert "map_ascii" in message


def test_more_agents_than_free_cells():
    message = raises_naming(
        "num_agents", {"map_ascii": "..#\n...", "num_agents": 6, "num_dynamic_obstacles": 0}
    )
    assert "5" in message  # the free cells available


def test_more_agents_and_obstacles_than_free_cells():
    message = raises_naming(
        "num_agents", {"map_ascii": "....\n....", "num_agents": 5, "num_dynamic_obstacles": 4}
    )
    assert "dynamic" in message


def test_generated_map_too_small_for_the_agents():
    raises_naming(
        "num_agents",
        {
            "map_generator": "empty",
            "map_height": 3,
            "map_width": 3,
            "num_agents": 12,
            "num_dynamic_obstacles": 0,
        },
    )


def test_goal_range_that_leaves_no_start():
    # Three free cells in a row, three agents, starts within 1 of the goal: no way to place
    # them (each goal's neighbourhood holds only other agents' starts).
    raises_naming(
        "goal_range",
        {"map_ascii": "...", "num_agents": 3, "num_dynamic_obstacles": 0, "goal_range": 1},
    )


def test_goal_range_on_a_map_of_isolated_cells():
    raises_naming(
        "goal_range",
        {"map_ascii": ".#.#.\n#####\n.#.#.", "num_agents": 2, "num_dynamic_obstacles": 0},
    )


def test_centre_region_too_small():
    raises_naming(
        "centre_fraction",
        {
            "map_ascii": "........\n" * 8,
            "num_agents": 10,
            "num_dynamic_obstacles": 0,
            "start_placement": "centre",
            "centre_fraction": 0.25,
        },
    )


def test_unreachable_goal_on_an_ascii_map():
    message = raises_naming(
        "goals", {"map_ascii": "A.#.a\n..#..", "num_agents": 1, "num_dynamic_obstacles": 0}
    )
    assert "unreachable" in message


def test_malformed_ascii_map_names_map_ascii():
    raises_naming("map_ascii", {"map_ascii": "...\n..", "num_agents": 1})
    raises_naming("map_ascii", {"map_ascii": "A.a\n.?.", "num_agents": 1})
    raises_naming("map_ascii", {"map_ascii": "A.a\nB..", "num_agents": 2})


def test_malformed_ascii_map_does_not_blame_map_file():
    with pytest.raises(ConfigError) as info:
        GridWorld({"map_ascii": "...\n..", "num_agents": 1})
    assert "map_file" not in str(info.value)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("ragged.txt", "...\n..\n"),
        ("letters.txt", "A.b\n...\n"),
        ("bad.map", "type octile\nheight 2\nwidth 2\nmap\n..\n"),
        ("bad.yaml", "map: {dimensions: [2], obstacles: []}\n"),
        ("evil.yaml", "map: !!python/object/apply:os.system ['true']\n"),
        ("empty.txt", "\n\n"),
    ],
)
def test_malformed_map_file(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    message = raises_naming("env_config.map_file", {"map_file": str(path), "num_agents": 1})
    assert name in message


def test_missing_map_file_and_unknown_extension(tmp_path):
    raises_naming("env_config.map_file", {"map_file": str(tmp_path / "nope.txt"), "num_agents": 1})
    path = tmp_path / "map.png"
    path.write_text("...")
    raises_naming("env_config.map_file", {"map_file": str(path), "num_agents": 1})


def test_num_agents_mismatching_the_maps_agents(tmp_path):
    message = raises_naming("num_agents", {"map_ascii": "A.a\nB.b", "num_agents": 3})
    assert "2" in message
    path = tmp_path / "two.txt"
    path.write_text("A.a\nB.b\n")
    raises_naming("num_agents", {"map_file": str(path), "num_agents": 1})


def test_a_valid_map_file_loads(tmp_path):
    path = tmp_path / "two.txt"
    path.write_text("A.a\nB.b\n")
    world = GridWorld({"map_file": str(path), "num_agents": 2, "num_dynamic_obstacles": 0})
    world.reset()
    assert world.positions.tolist() == [[0, 0], [1, 0]]
    assert world.goal_positions.tolist() == [[0, 2], [1, 2]]


# ------------------------------------------------------------------------------------------------
# Reset options


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"starts": [[0, 0]], "goals": [[0, 0]]}, "own goal"),
        ({"starts": [[0, 0]], "goals": [[0, 9]]}, "outside"),
        ({"starts": [[0, 0]], "goals": [[1, 1]]}, "static obstacle"),
        ({"starts": [[0, 0], [0, 1]], "goals": [[0, 2], [0, 3]]}, "starts"),
        ({"starts": [[0, 0]], "goals": [[1, 5]]}, "unreachable"),
        ({"start": [[0, 0]]}, "unknown"),
    ],
)
def test_bad_reset_options(options, field):
    world = make_world("A...#.\n.#.a#.", 1)
    with pytest.raises(ConfigError, match=field):
        world.reset(options=options)


# ------------------------------------------------------------------------------------------------
# Actions


@pytest.mark.parametrize(
    "actions",
    [
        np.zeros(3, dtype=np.int64),  # too few
        np.zeros(5, dtype=np.int64),  # too many
        np.zeros((4, 1), dtype=np.int64),  # wrong shape
        np.int64(0),  # a scalar
        np.array([0, 0, 0, 9]),  # out of range (8-connected: 0..8)
        np.array([0, -1, 0, 0]),
        np.array([0.0, 0.5, 1.0, 2.0]),  # non-integer floats
        np.array([0.0, np.nan, 1.0, 2.0]),
        np.array(["a", "b", "c", "d"]),
        [0, 1, 2, 3.5],
    ],
)
def test_bad_actions_raise_value_error_naming_actions(actions):
    world = GridWorld({"scenario": "tiny", "seed": 0})
    world.reset()
    with pytest.raises(ValueError, match="actions"):
        world.step(actions)


def test_four_connected_actions_out_of_range():
    world = GridWorld({"scenario": "tiny", "seed": 0, "connectivity": 4})
    world.reset()
    with pytest.raises(ValueError, match="actions"):
        world.step(np.array([0, 5, 0, 0]))


@settings(max_examples=80, deadline=None)
@given(
    dtype=st.sampled_from(["i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8"]),
    order=st.sampled_from(["<", ">"]),
    values=st.lists(st.integers(-300, 300), min_size=4, max_size=4),
)
def test_actions_of_any_integer_dtype_are_accepted_exactly_when_in_range(dtype, order, values):
    """Any width, signedness and byte order: 0..8 passes as those actions, anything else fails."""
    info = np.iinfo(dtype)
    values = [min(max(v, info.min), info.max) for v in values]
    actions = np.array(values, dtype=order + dtype)
    world = GridWorld({"scenario": "tiny", "seed": 0})
    world.reset(seed=0)
    if all(0 <= v <= 8 for v in values):
        world.step(actions)
        assert world.t == 1
    else:
        with pytest.raises(ValueError, match=r"actions: -?[0-9]+ is out of range; allowed 0\.\.8"):
            world.step(actions)


def test_integer_valued_actions_of_any_kind_are_accepted():
    world = GridWorld({"scenario": "tiny", "seed": 0})
    world.reset()
    world.step(np.array([0.0, 1.0, 2.0, 3.0]))
    world.step([0, 1, 2, 3])
    world.step(np.array([0, 1, 2, 3], dtype=np.uint8))
    world.step(np.array([0, 1, 2, 3], dtype=np.int32))
