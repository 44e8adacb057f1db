"""Property tests: any env config or map file a user writes gives a valid world or one ConfigError.

Never another exception, never a traceback: `abmapper` prints a `ConfigError` as one
`abmapper: <msg>` line. Maps are drawn in the three file formats (ASCII, MovingAI, the authors'
YAML), well-formed and damaged, and written to disk as a user would.
"""

from __future__ import annotations

import string

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rllib_abmapper.cli import _key_values
from rllib_abmapper.env.config import MAX_MAP_SIDE, SCENARIOS, ConfigError, EnvConfig
from rllib_abmapper.env.grid_world import GridWorld

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# Values of every kind a YAML can hold, for any field.
ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
FIELDS = [*EnvConfig.model_fields, "num_agent", "rewards.scale", "map"]
SMALL = {"map_height": 12, "map_width": 12, "num_agents": 3, "num_dynamic_obstacles": 2}


def build(config: object) -> GridWorld | None:
    """A world, or None after a one-line-able ConfigError; any other exception fails the test."""
    try:
        return GridWorld(config)  # type: ignore[arg-type]
    except ConfigError as err:
        assert str(err).strip(), "an empty message"
        assert "Traceback" not in str(err)
        return None


@SETTINGS
@given(
    scenario=st.one_of(st.sampled_from(sorted(SCENARIOS)), ANY_VALUE),
    overrides=st.dictionaries(st.sampled_from(FIELDS), ANY_VALUE, max_size=4),
)
def test_any_env_config_gives_a_world_or_a_config_error(scenario, overrides):
    config = {"scenario": scenario, **SMALL, **overrides}
    world = build(config)
    if world is not None:
        world.reset(seed=0)
        assert world.num_agents == world.config.num_agents


@SETTINGS
@given(raw=ANY_VALUE)
def test_a_non_mapping_env_config_is_a_config_error(raw):
    if raw is None or isinstance(raw, dict):
        return  # None is the default scenario, a dict is the case above
    with pytest.raises(ConfigError, match="env_config"):
        GridWorld(raw)


# ------------------------------------------------------------------ map files

CELLS = st.sampled_from(list(".#@") + list("AaBb") + ["x", " ", "\t"])


def ascii_text(rows: list[list[str]]) -> str:
    return "\n".join("".join(r) for r in rows) + "\n"


def movingai_text(rows: list[list[str]], header: tuple[str, str]) -> str:
    body = "\n".join("".join("@" if c in "#@" else "." for c in r) for r in rows)
    return f"type octile\nheight {header[0]}\nwidth {header[1]}\nmap\n{body}\n"


def yaml_text(rows: list[list[str]], dims: object, extra: dict) -> str:
    obstacles = [(x, y) for y, r in enumerate(rows) for x, c in enumerate(r) if c in "#@"]
    data = {"map": {"dimensions": dims, "obstacles": [list(o) for o in obstacles]}, **extra}
    return yaml.safe_dump(data)


GRIDS = st.lists(st.lists(CELLS, min_size=1, max_size=9), min_size=1, max_size=9)
NUMBER_TEXT = st.one_of(
    st.integers(-2, 12).map(str), st.sampled_from(["0", "x", "", "100000", str(MAX_MAP_SIDE + 1)])
)


@SETTINGS
@given(
    rows=GRIDS,
    kind=st.sampled_from(["txt", "map", "yaml"]),
    header=st.tuples(NUMBER_TEXT, NUMBER_TEXT),
    dims=st.one_of(st.tuples(st.integers(-1, 12), st.integers(-1, 12)).map(list), ANY_VALUE),
    agents=st.sampled_from([{}, {"agents": [{"name": "a", "start": [0, 0], "goal": [1, 0]}]}]),
    num_agents=st.integers(1, 5),
)
def test_any_map_file_gives_a_world_or_a_config_error(
    tmp_path, rows, kind, header, dims, agents, num_agents
):
    if kind == "txt":
        text = ascii_text(rows)
    elif kind == "map":
        text = movingai_text(rows, header)
    else:
        text = yaml_text(rows, dims, agents)
    path = tmp_path / f"m.{kind}"
    path.write_text(text)
    config = {"scenario": "tiny", "map_file": str(path), "num_agents": num_agents}
    world = build({**config, "num_dynamic_obstacles": 1})
    if world is not None:
        world.reset(seed=0)
        assert world.grid_map.height <= MAX_MAP_SIDE


@pytest.mark.parametrize("kind", ["txt", "map", "yaml"])
def test_a_huge_map_is_refused_by_size_before_it_is_allocated(tmp_path, kind):
    side = 100_000
    path = tmp_path / f"huge.{kind}"
    if kind == "map":
        path.write_text(f"type octile\nheight {side}\nwidth {side}\nmap\n")
    elif kind == "yaml":
        path.write_text(f"map: {{dimensions: [{side}, {side}], obstacles: []}}\n")
    else:
        path.write_text(("." * 2000 + "\n") * 3)  # 2000 columns: too wide, small file
    with pytest.raises(ConfigError, match=f"allowed: at most {MAX_MAP_SIDE} on each side"):
        GridWorld({"scenario": "tiny", "map_file": str(path)})


def test_a_map_without_free_cells_blames_the_map_not_the_obstacles(tmp_path):
    path = tmp_path / "walls.txt"
    path.write_text("####\n####\n")
    with pytest.raises(ConfigError) as info:
        GridWorld({"scenario": "tiny", "map_file": str(path)})
    message = str(info.value)
    assert message.startswith("env_config.map_file:") and "no free cell" in message
    assert "num_dynamic_obstacles" not in message


def test_a_list_as_scenario_is_a_config_error():
    with pytest.raises(ConfigError, match=r"env_config.scenario: unknown scenario \['tiny'\]"):
        GridWorld({"scenario": ["tiny"]})


# ------------------------------------------------------------------ --set KEY=VALUE

KEY_PART = st.text(string.ascii_lowercase + "_", min_size=0, max_size=6)


@SETTINGS
@given(
    items=st.lists(
        st.tuples(st.lists(KEY_PART, min_size=1, max_size=3), st.text(max_size=8)),
        max_size=4,
    ),
)
def test_any_set_arguments_parse_or_give_a_config_error(items):
    argv = [f"{'.'.join(parts)}={value}" for parts, value in items]
    try:
        out = _key_values(argv, "--set", nested=True)
    except ConfigError as err:
        assert str(err).startswith("--set ")
        return
    assert isinstance(out, dict)


def test_dotted_set_keys_nest_and_merge():
    out = _key_values(
        ["rewards.scale=0.1", "rewards={move: -0.1}", "rewards.goal=3", "num_agents=4"],
        "--set",
        nested=True,
    )
    assert out == {"rewards": {"scale": 0.1, "move": -0.1, "goal": 3}, "num_agents": 4}
    assert GridWorld({"scenario": "tiny", **out}).config.rewards.scale == 0.1
    # compare --config keeps the dotted key whole: it sets paths in a tuned config.
    assert _key_values(["model_config.x=1"], "--config") == {"model_config.x": 1}
    with pytest.raises(ConfigError, match="rewards is 1, not a mapping"):
        _key_values(["rewards=1", "rewards.scale=2"], "--set", nested=True)
