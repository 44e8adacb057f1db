from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.map_formats import (
    MapFormatError,
    MapSpec,
    load_map,
    parse_ascii,
    parse_movingai,
    parse_reference_yaml,
    to_movingai,
    to_reference_yaml,
)

REFERENCE_DIR = Path(os.environ.get("ABMAPPER_REFERENCE_MAPS", "/work/shared/reference_maps"))

TUPLE_YAML = """\
map:
  dimensions:
  - 5
  - 3
  obstacles:
  - !!python/tuple
    - 4
    - 0
  - !!python/tuple
    - 1
    - 2
"""


def _grid(seed: int = 0, shape: tuple[int, int] = (7, 9)) -> GridMap:
    rng = np.random.default_rng(seed)
    return GridMap(rng.random(shape) < 0.3, name="g")


def _yaml(body: str) -> str:
    return "map:\n  dimensions: [5, 3]\n  obstacles: [[0, 0]]\n" + body


# ---------------------------------------------------------------- reference YAML


def test_yaml_python_tuple_format():
    spec = parse_reference_yaml(TUPLE_YAML)
    assert isinstance(spec, MapSpec)
    assert spec.grid_map.obstacles.shape == (3, 5)
    assert sorted(map(tuple, np.argwhere(spec.grid_map.obstacles).tolist())) == [(0, 4), (2, 1)]
    assert spec.starts is None and spec.goals is None


def test_yaml_round_trip():
    gm = _grid(1)
    text = to_reference_yaml(gm)
    assert "!!python/tuple" in text
    np.testing.assert_array_equal(parse_reference_yaml(text).grid_map.obstacles, gm.obstacles)


def test_yaml_round_trip_empty_and_agents():
    gm = GridMap(np.zeros((3, 4), bool))
    assert not parse_reference_yaml(to_reference_yaml(gm)).grid_map.obstacles.any()
    starts, goals = np.array([[0, 1], [2, 3]]), np.array([[1, 1], [0, 0]])
    spec = parse_reference_yaml(to_reference_yaml(gm, starts, goals))
    np.testing.assert_array_equal(spec.starts, starts)
    np.testing.assert_array_equal(spec.goals, goals)


def test_yaml_agents_xy_to_row_col():
    spec = parse_reference_yaml(
        _yaml(
            "agents:\n"
            "- {name: a, start: [4, 2], goal: !!python/tuple [1, 0]}\n"
            "- {name: b, start: [0, 1], goal: [3, 2]}\n"
        )
    )
    assert spec.starts.dtype == np.int64
    np.testing.assert_array_equal(spec.starts, [[2, 4], [1, 0]])
    np.testing.assert_array_equal(spec.goals, [[0, 1], [2, 3]])


def test_yaml_unsafe_tag_rejected(tmp_path):
    marker = tmp_path / "pwned"
    text = f'map: !!python/object/apply:os.system ["touch {marker}"]\n'
    with pytest.raises(MapFormatError, match="python/object/apply"):
        parse_reference_yaml(text)
    assert not marker.exists()
    with pytest.raises(MapFormatError, match="line 1"):
        parse_reference_yaml("map: !!python/name:os.system\n")


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("map: [1, 2\n  dimensions: 3\n", ["invalid YAML", "line"]),
        ("agents: []\n", ["'map'"]),
        ("- 1\n- 2\n", ["top level"]),
        ("map:\n  obstacles: []\n", ["map.dimensions"]),
        ("map:\n  dimensions: [5]\n", ["map.dimensions", "line 2"]),
        ("map:\n  dimensions: [5, 0]\n", ["map.dimensions", "positive"]),
        ("map:\n  dimensions: [5, x]\n", ["map.dimensions"]),
        ("map:\n  dimensions: [5, true]\n", ["map.dimensions"]),
        ("map:\n  dimensions: [5, 3]\n  obstacles: 4\n", ["map.obstacles"]),
        ("map:\n  dimensions: [5, 3]\n  obstacles:\n  - [1, 2, 3]\n", ["map.obstacles[0]"]),
        ("map:\n  dimensions: [5, 3]\n  obstacles:\n  - [0, 0]\n  - [1.5, 0]\n", ["[1]"]),
        (
            "map:\n  dimensions: [5, 3]\n  obstacles:\n  - [0, 0]\n  - [5, 0]\n",
            ["map.obstacles[1]", "[5, 0]", "out of bounds", "[0, 5)", "[0, 3)", "line 5"],
        ),
        ("map:\n  dimensions: [5, 3]\n  obstacles:\n  - [0, -1]\n", ["out of bounds"]),
        ("map:\n  dimensions: [5, 3]\nextra: 1\n", ["'extra'", "allowed: map, agents"]),
        (
            "map:\n  dimensions: [5, 3]\n  size: 4\n",
            ["'size'", "allowed: dimensions, obstacles", "line 3"],
        ),
    ],
)
def test_yaml_errors(text, fragments):
    with pytest.raises(MapFormatError) as info:
        parse_reference_yaml(text, source="maps/bad.yaml")
    message = str(info.value)
    assert message.startswith("maps/bad.yaml: ")
    for fragment in fragments:
        assert fragment in message


@pytest.mark.parametrize(
    ("agents", "fragments"),
    [
        ("- {start: [5, 0], goal: [1, 1]}\n", ["agents[0].start", "out of bounds"]),
        ("- {name: r2, start: [1, 1], goal: [0, 3]}\n", ["agents[0] ('r2').goal", "bounds"]),
        ("- {start: [0, 0], goal: [1, 1]}\n", ["agents[0].start", "obstacle"]),
        (
            "- {start: [1, 1], goal: [2, 2]}\n- {start: [1, 1], goal: [3, 2]}\n",
            ["agents[1].start", "duplicates", "agents[0]"],
        ),
        (
            "- {start: [1, 1], goal: [2, 2]}\n- {start: [1, 2], goal: [2, 2]}\n",
            ["agents[1].goal", "duplicates"],
        ),
        ("- {start: [1, 1]}\n", ["agents[0]", "'goal'"]),
        ("- {start: [1, 1], goal: [2, 2], speed: 3}\n", ["'speed'", "name, start, goal"]),
        ("- {start: 4, goal: [2, 2]}\n", ["agents[0].start", "[x, y]"]),
        ("- 7\n", ["agents[0]"]),
        ("  name: x\n", ["'agents' must be a list"]),
    ],
)
def test_yaml_agent_errors(agents, fragments):
    with pytest.raises(MapFormatError) as info:
        parse_reference_yaml(_yaml("agents:\n" + agents))
    message = str(info.value)
    assert message.startswith("<string>: ")
    for fragment in fragments:
        assert fragment in message


# ---------------------------------------------------------------- MovingAI

MOVINGAI = "type octile\nheight 3\nwidth 4\nmap\n.@G.\nSTOW\n....\n"


def test_movingai_parse():
    spec = parse_movingai(MOVINGAI)
    expected = [[0, 1, 0, 0], [0, 1, 1, 1], [0, 0, 0, 0]]
    np.testing.assert_array_equal(spec.grid_map.obstacles, np.array(expected, bool))
    assert spec.starts is None and spec.goals is None


def test_movingai_width_before_height_and_crlf():
    text = "type octile\r\nwidth 4\r\nheight 3\r\nmap\r\n" + "....\r\n" * 3
    assert parse_movingai(text).grid_map.obstacles.shape == (3, 4)


def test_movingai_round_trip():
    gm = _grid(2, (6, 11))
    np.testing.assert_array_equal(parse_movingai(to_movingai(gm)).grid_map.obstacles, gm.obstacles)


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("", ["line 1", "type"]),
        ("octile\nheight 3\nwidth 4\nmap\n", ["line 1", "type"]),
        ("type octile\nheight three\nwidth 4\nmap\n", ["line 2", "height three"]),
        ("type octile\nheight 3\nheight 4\nmap\n", ["line 3"]),
        ("type octile\nheight 3\nwidth 4\n", ["line 4", "missing"]),
        ("type octile\nheight 3\nwidth 4\ngrid\n....\n", ["line 4", "'map'"]),
        ("type octile\nheight 3\nwidth 4\nmap\n....\n....\n", ["expected 3 map rows", "found 2"]),
        ("type octile\nheight 2\nwidth 4\nmap\n....\n....\n....\n", ["expected 2", "found 3"]),
        (
            "type octile\nheight 3\nwidth 4\nmap\n....\n...\n....\n",
            ["line 6", "row 1", "length 3", "expected 4"],
        ),
        (
            "type octile\nheight 2\nwidth 4\nmap\n....\n..x.\n",
            ["line 6", "'x'", "row 1", "column 2", "'@'", "'G'"],
        ),
    ],
)
def test_movingai_errors(text, fragments):
    with pytest.raises(MapFormatError) as info:
        parse_movingai(text, source="m.map")
    message = str(info.value)
    assert message.startswith("m.map: ")
    for fragment in fragments:
        assert fragment in message


# ---------------------------------------------------------------- ASCII


def test_ascii_parse_with_agents():
    text = "\n\n  \n.A#b.   \n.#B..\n@a...\n\n"
    spec = parse_ascii(text)
    expected = [[0, 0, 1, 0, 0], [0, 1, 0, 0, 0], [1, 0, 0, 0, 0]]
    np.testing.assert_array_equal(spec.grid_map.obstacles, np.array(expected, bool))
    np.testing.assert_array_equal(spec.starts, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(spec.goals, [[2, 1], [0, 3]])
    assert spec.starts.dtype == np.int64


def test_ascii_without_agents_round_trips_to_ascii():
    gm = _grid(3)
    spec = parse_ascii(gm.to_ascii())
    np.testing.assert_array_equal(spec.grid_map.obstacles, gm.obstacles)
    assert spec.starts is None and spec.goals is None


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("\n \n", ["no rows"]),
        ("...\n..\n...\n", ["line 2", "row 1", "2 cells", "expected 3"]),
        ("...\n.?.\n", ["line 2", "'?'", "row 1", "column 1", "'#'"]),
        ("\n...\n. .\n", ["line 3", "' '", "row 1", "column 1"]),
        ("A..\n...\n", ["'A'", "no goal", "'a'"]),
        ("..b\nB.a\n", ["'a'", "no start", "'A'"]),
        ("A.a\nC.c\n", ["contiguously", "'B'"]),
        ("A.a\nA..\n", ["line 2", "'A'", "repeats"]),
    ],
)
def test_ascii_errors(text, fragments):
    with pytest.raises(MapFormatError) as info:
        parse_ascii(text, source="a.txt")
    message = str(info.value)
    assert message.startswith("a.txt: ")
    for fragment in fragments:
        assert fragment in message


# ---------------------------------------------------------------- load_map


def test_load_map_dispatch(tmp_path):
    gm = _grid(4)
    (tmp_path / "w.yml").write_text(to_reference_yaml(gm))
    (tmp_path / "w.map").write_text(to_movingai(gm))
    (tmp_path / "w.ascii").write_text(gm.to_ascii())
    (tmp_path / "w.txt").write_text("A.\n.a\n")
    for name in ("w.yml", "w.map", "w.ascii"):
        spec = load_map(tmp_path / name)
        np.testing.assert_array_equal(spec.grid_map.obstacles, gm.obstacles)
        assert spec.grid_map.name == "w"
    np.testing.assert_array_equal(load_map(str(tmp_path / "w.txt")).goals, [[1, 1]])


def test_load_map_errors(tmp_path):
    with pytest.raises(MapFormatError, match=r"\.json.*\.yaml.*\.map.*\.txt"):
        load_map(tmp_path / "m.json")
    with pytest.raises(MapFormatError, match="does not exist"):
        load_map(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 1\nwidth 2\nmap\n.?\n")
    with pytest.raises(MapFormatError, match=str(bad)):
        load_map(bad)


# ---------------------------------------------------------------- authors' maps (outside the repo)

needs_reference = pytest.mark.skipif(
    not REFERENCE_DIR.is_dir(), reason=f"reference maps not found at {REFERENCE_DIR}"
)


@needs_reference
@pytest.mark.parametrize(
    ("name", "shape", "cells"),
    [
        ("hard.yaml", (25, 31), 210),
        ("60_65_hard.yaml", (60, 65), 1023),
        ("20_20.yaml", (20, 20), 3),
    ],
)
def test_reference_maps(name, shape, cells):
    path = REFERENCE_DIR / name
    if not path.is_file():
        pytest.skip(f"{path} not found")
    gm = load_map(path).grid_map
    assert gm.obstacles.shape == shape
    assert int(gm.obstacles.sum()) == cells


@needs_reference
def test_all_reference_maps_load():
    paths = sorted(REFERENCE_DIR.glob("*.yaml"))
    assert paths
    for path in paths:
        spec = load_map(path)
        assert spec.grid_map.obstacles.any()
