"""Loading and writing user maps: the authors' YAML, MovingAI `.map` and ASCII art.

All parsers return a `MapSpec`: the static `GridMap` plus, where the file fixes them, the agents'
starts and goals as `(N, 2)` int64 arrays of `(row, col)`. Every malformed input raises
`MapFormatError`, whose message names the source, the line or field at fault and what is allowed.

The YAML reader uses a `yaml.SafeLoader` subclass that understands exactly one extra tag,
`!!python/tuple` (the authors' files write obstacles that way); every other Python tag is refused,
so loading a map can never run code.

Longer than 500 lines on purpose: one concept, three small parsers and their writers, sharing the
error type and the size checks.
"""

from __future__ import annotations

import os
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rllib_abmapper.env.config import MAX_MAP_SIDE
from rllib_abmapper.env.grid_map import GridMap

STRING_SOURCE = "<string>"
MAP_EXTENSIONS = {
    ".yaml": "reference YAML",
    ".yml": "reference YAML",
    ".map": "MovingAI",
    ".txt": "ASCII art",
    ".ascii": "ASCII art",
}

_YAML_TOP_KEYS = ("map", "agents")
_YAML_MAP_KEYS = ("dimensions", "obstacles")
_YAML_AGENT_KEYS = ("name", "start", "goal")

_MOVINGAI_FREE = ".GS"
_MOVINGAI_BLOCKED = "@OTW"

_ASCII_FREE = "."
_ASCII_BLOCKED = "#@"
_ASCII_ALLOWED = "'.' (free), '#' or '@' (obstacle), 'A'-'Z' (agent start), 'a'-'z' (its goal)"


class MapFormatError(ValueError):
    """A map file or string that cannot be read.

    The message names the source (file path or `"<string>"`), the line or field that is wrong
    and what is allowed there.
    """


@dataclass(frozen=True, eq=False)
class MapSpec:
    """A loaded map with the agents' fixed starts and goals, where the source gives them.

    Attributes:
        grid_map: the static obstacles.
        starts: `(N, 2)` int64 `(row, col)` start of each agent, or None if the source has none.
        goals: `(N, 2)` int64 `(row, col)` goal of each agent, or None if the source has none.

    Equality is identity (`eq=False`), as for `GridMap`: the fields are numpy arrays.
    """

    grid_map: GridMap
    starts: np.ndarray | None = None
    goals: np.ndarray | None = None


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


#: The largest map file read: a YAML map of MAX_MAP_SIDE**2 obstacles is about 20 MB.
MAX_MAP_FILE_BYTES = 64 * 2**20


def _check_size(source: str, height: int, width: int, line: str = "") -> None:
    """Refuses a map larger than MAX_MAP_SIDE on either side, before its grid is allocated."""
    if height > MAX_MAP_SIDE or width > MAX_MAP_SIDE:
        raise MapFormatError(
            f"{source}: {line}the map is {height} x {width} (rows x columns); allowed: at most "
            f"{MAX_MAP_SIDE} on each side"
        )


def load_map(path: str | os.PathLike) -> MapSpec:
    """Loads a map file, choosing the format by its extension.

    `.yaml` / `.yml` are read as the authors' reference YAML, `.map` as MovingAI and
    `.txt` / `.ascii` as ASCII art. The map is named after the file's stem.

    Args:
        path: the map file.

    Returns:
        The parsed map with the starts and goals the file fixes, if any.

    Raises:
        MapFormatError: for an unknown extension, a missing or unreadable file, or bad content.
    """
    file = Path(path)
    ext = file.suffix.lower()
    if ext not in MAP_EXTENSIONS:
        allowed = ", ".join(f"{e} ({kind})" for e, kind in MAP_EXTENSIONS.items())
        raise MapFormatError(
            f"{file}: unknown map file extension {file.suffix or '(none)'!r}; allowed: {allowed}"
        )
    if not file.is_file():
        what = "is not a file" if file.exists() else "does not exist"
        raise MapFormatError(f"{file}: cannot load map: the path {what}")
    try:
        size = file.stat().st_size
        if size > MAX_MAP_FILE_BYTES:
            raise MapFormatError(
                f"{file}: the map file has {size:,} bytes; allowed: at most "
                f"{MAX_MAP_FILE_BYTES:,} (maps of at most {MAX_MAP_SIDE} x {MAX_MAP_SIDE} cells)"
            )
        text = file.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise MapFormatError(f"{file}: map files must be UTF-8 text ({err})") from err
    except OSError as err:
        raise MapFormatError(f"{file}: cannot read map file ({err})") from err
    source = str(file)
    if MAP_EXTENSIONS[ext] == "reference YAML":
        return parse_reference_yaml(text, source)
    if MAP_EXTENSIONS[ext] == "MovingAI":
        return parse_movingai(text, source)
    return parse_ascii(text, source)


def _map_name(source: str, kind: str) -> str:
    return f"{kind}-map" if source == STRING_SOURCE else Path(source).stem


def _cells(rows_cols: list[tuple[int, int]]) -> np.ndarray:
    out = np.array(rows_cols, dtype=np.int64).reshape(-1, 2)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------------
# Reference YAML
# --------------------------------------------------------------------------------------------


class _TupleSafeLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that also builds `!!python/tuple` sequences, and nothing else unsafe."""


def _construct_tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple:
    if not isinstance(node, yaml.SequenceNode):
        raise yaml.constructor.ConstructorError(
            None, None, f"!!python/tuple must tag a sequence, got a {node.id}", node.start_mark
        )
    return tuple(loader.construct_sequence(node, deep=True))


_TupleSafeLoader.add_constructor("tag:yaml.org,2002:python/tuple", _construct_tuple)


def _node_line(node: yaml.Node | None, *path: str | int) -> int | None:
    """1-based line of the node at `path` (mapping keys / sequence indices), or of its parent."""
    line = None if node is None else node.start_mark.line + 1
    for step in path:
        child = None
        if isinstance(node, yaml.MappingNode) and isinstance(step, str):
            child = next((v for k, v in node.value if getattr(k, "value", None) == step), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(step, int):
            child = node.value[step] if 0 <= step < len(node.value) else None
        if child is None:
            break
        node = child
        line = node.start_mark.line + 1
    return line


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_int_pair(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and len(value) == 2 and all(map(_is_int, value))


def parse_reference_yaml(text: str, source: str = STRING_SOURCE) -> MapSpec:
    """Parses the authors' YAML map format.

    The format is `map: {dimensions: [width, height], obstacles: [(x, y), ...]}` with obstacles
    usually tagged `!!python/tuple`; `x` is the column and `y` the row. An optional top-level
    `agents: [{name, start: [x, y], goal: [x, y]}, ...]` fixes the starts and goals.

    Args:
        text: the YAML document.
        source: the file path, or `"<string>"`, for error messages and the map's name.

    Returns:
        The map, with starts and goals as `(row, col)` arrays when `agents` is given.

    Raises:
        MapFormatError: on YAML syntax errors, unsafe tags, unknown keys, ill-typed or
            out-of-bounds values, agents on obstacles, or duplicate starts or goals.
    """
    root, data = _load_yaml(text, source)

    def fail(message: str, *path: str | int) -> MapFormatError:
        line = _node_line(root, *path)
        where = f"line {line}: " if line is not None else ""
        return MapFormatError(f"{source}: {where}{message}")

    if not isinstance(data, dict):
        raise fail(
            f"expected a mapping with the keys {', '.join(_YAML_TOP_KEYS)} at the top level, "
            f"got {type(data).__name__}"
        )
    for key in data:
        if key not in _YAML_TOP_KEYS:
            raise fail(f"unknown top-level key {key!r}; allowed: {', '.join(_YAML_TOP_KEYS)}", key)
    if "map" not in data:
        raise fail("missing the top-level key 'map' (with 'dimensions' and 'obstacles')")
    map_data = data["map"]
    if not isinstance(map_data, dict):
        raise fail(
            f"'map' must be a mapping with the keys {', '.join(_YAML_MAP_KEYS)}, "
            f"got {type(map_data).__name__}",
            "map",
        )
    for key in map_data:
        if key not in _YAML_MAP_KEYS:
            raise fail(
                f"unknown key {key!r} under 'map'; allowed: {', '.join(_YAML_MAP_KEYS)}",
                "map",
                key,
            )

    if "dimensions" not in map_data:
        raise fail("missing 'map.dimensions' ([width, height], two positive integers)", "map")
    dims = map_data["dimensions"]
    if not _is_int_pair(dims) or min(dims) < 1:
        raise fail(
            f"map.dimensions must be [width, height], two positive integers; got {dims!r}",
            "map",
            "dimensions",
        )
    width, height = int(dims[0]), int(dims[1])
    line = _node_line(root, "map", "dimensions")
    _check_size(source, height, width, f"line {line}: " if line is not None else "")
    bounds = f"x must be in [0, {width}) and y in [0, {height})"

    obstacles = map_data.get("obstacles")
    if obstacles is None:
        obstacles = []
    if not isinstance(obstacles, (list, tuple)):
        raise fail(
            f"map.obstacles must be a list of (x, y) integer pairs, got {type(obstacles).__name__}",
            "map",
            "obstacles",
        )
    grid = np.zeros((height, width), dtype=bool)
    if obstacles:
        for i, cell in enumerate(obstacles):
            if not _is_int_pair(cell):
                raise fail(
                    f"map.obstacles[{i}] must be an (x, y) pair of integers, got {cell!r}",
                    "map",
                    "obstacles",
                    i,
                )
        xy = np.array(obstacles, dtype=np.int64)
        outside = (xy[:, 0] < 0) | (xy[:, 0] >= width) | (xy[:, 1] < 0) | (xy[:, 1] >= height)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise fail(
                f"map.obstacles[{i}] = {list(obstacles[i])} is out of bounds for dimensions "
                f"[{width}, {height}]: {bounds}",
                "map",
                "obstacles",
                i,
            )
        grid[xy[:, 1], xy[:, 0]] = True
    grid_map = GridMap(grid, name=_map_name(source, "yaml"))

    agents = data.get("agents")
    if agents is None or (isinstance(agents, (list, tuple)) and not agents):
        return MapSpec(grid_map)
    if not isinstance(agents, (list, tuple)):
        raise fail(
            "'agents' must be a list of mappings {name, start: [x, y], goal: [x, y]}, "
            f"got {type(agents).__name__}",
            "agents",
        )
    cells: dict[str, list[tuple[int, int]]] = {"start": [], "goal": []}
    seen: dict[str, dict[tuple[int, int], int]] = {"start": {}, "goal": {}}
    for i, agent in enumerate(agents):
        if not isinstance(agent, dict):
            raise fail(
                f"agents[{i}] must be a mapping with the keys {', '.join(_YAML_AGENT_KEYS)}, "
                f"got {agent!r}",
                "agents",
                i,
            )
        label = f"agents[{i}]" + (f" ({agent['name']!r})" if "name" in agent else "")
        for key in agent:
            if key not in _YAML_AGENT_KEYS:
                raise fail(
                    f"unknown key {key!r} in {label}; allowed: {', '.join(_YAML_AGENT_KEYS)}",
                    "agents",
                    i,
                    key,
                )
        for key in ("start", "goal"):
            if key not in agent:
                raise fail(f"{label} is missing '{key}' ([x, y])", "agents", i)
            value = agent[key]
            if not _is_int_pair(value):
                raise fail(
                    f"{label}.{key} must be an [x, y] pair of integers, got {value!r}",
                    "agents",
                    i,
                    key,
                )
            x, y = int(value[0]), int(value[1])
            if not (0 <= x < width and 0 <= y < height):
                raise fail(
                    f"{label}.{key} = [{x}, {y}] is out of bounds for dimensions "
                    f"[{width}, {height}]: {bounds}",
                    "agents",
                    i,
                    key,
                )
            if grid[y, x]:
                raise fail(
                    f"{label}.{key} = [{x}, {y}] is on an obstacle; {key}s must be free cells",
                    "agents",
                    i,
                    key,
                )
            if (y, x) in seen[key]:
                raise fail(
                    f"{label}.{key} = [{x}, {y}] duplicates the {key} of "
                    f"agents[{seen[key][(y, x)]}]; each agent needs its own {key}",
                    "agents",
                    i,
                    key,
                )
            seen[key][(y, x)] = i
            cells[key].append((y, x))
    return MapSpec(grid_map, starts=_cells(cells["start"]), goals=_cells(cells["goal"]))


def _load_yaml(text: str, source: str) -> tuple[yaml.Node | None, Any]:
    """Composes (for line numbers) and constructs one YAML document with the safe loader."""
    loader = _TupleSafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = " ".join(p for p in (err.context, err.problem) if p)
        hint = ""
        if isinstance(err, yaml.constructor.ConstructorError):
            hint = " (only plain YAML plus the !!python/tuple tag is allowed)"
        raise MapFormatError(f"{source}: {where}invalid YAML: {problem}{hint}") from err
    except yaml.YAMLError as err:
        raise MapFormatError(f"{source}: invalid YAML: {err}") from err
    finally:
        loader.dispose()
    return node, data


def to_reference_yaml(
    grid_map: GridMap, starts: np.ndarray | None = None, goals: np.ndarray | None = None
) -> str:
    """Writes a map in the authors' YAML format (obstacles as `!!python/tuple` `(x, y)`).

    Args:
        grid_map: the map to write.
        starts: optional `(N, 2)` `(row, col)` starts, written under `agents`.
        goals: optional `(N, 2)` `(row, col)` goals; required with `starts`.

    Returns:
        The YAML text; `parse_reference_yaml` reads it back to the same obstacles (and agents).

    Raises:
        ValueError: if only one of `starts` and `goals` is given, or their shapes differ.
    """
    lines = ["map:", "  dimensions:", f"  - {grid_map.width}", f"  - {grid_map.height}"]
    cells = np.argwhere(grid_map.obstacles)  # row-major: by y, then x, as the authors' files
    if cells.size == 0:
        lines.append("  obstacles: []")
    else:
        lines.append("  obstacles:")
        for row, col in cells.tolist():
            lines.extend(("  - !!python/tuple", f"    - {col}", f"    - {row}"))
    if (starts is None) != (goals is None):
        raise ValueError("to_reference_yaml needs both starts and goals, or neither")
    if starts is not None and goals is not None:
        starts, goals = np.asarray(starts).reshape(-1, 2), np.asarray(goals).reshape(-1, 2)
        if starts.shape != goals.shape:
            raise ValueError(f"starts {starts.shape} and goals {goals.shape} differ in shape")
        if len(starts):
            lines.append("agents:")
        for i, ((sr, sc), (gr, gc)) in enumerate(zip(starts.tolist(), goals.tolist(), strict=True)):
            lines.extend((f"- name: agent{i}", f"  start: [{sc}, {sr}]", f"  goal: [{gc}, {gr}]"))
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# MovingAI .map
# --------------------------------------------------------------------------------------------


def parse_movingai(text: str, source: str = STRING_SOURCE) -> MapSpec:
    """Parses the MovingAI benchmark `.map` format.

    The header is `type octile`, `height H`, `width W` (either order) and `map`, followed by
    `H` rows of `W` characters: `.`, `G`, `S` are passable; `@`, `O`, `T`, `W` are blocked.

    Args:
        text: the file's content.
        source: the file path, or `"<string>"`, for error messages and the map's name.

    Returns:
        The map; MovingAI maps fix no agents, so starts and goals are None.

    Raises:
        MapFormatError: on a missing or malformed header line, a wrong number of rows, a row of
            the wrong length, or an unknown character.
    """
    lines = [line.rstrip() for line in text.splitlines()]
    header_form = "the header is 'type octile', 'height H', 'width W', 'map'"

    def header_line(i: int) -> list[str]:
        if i >= len(lines):
            raise MapFormatError(f"{source}: line {i + 1}: missing header line; {header_form}")
        return lines[i].split()

    first = header_line(0)
    if len(first) != 2 or first[0].lower() != "type":
        raise MapFormatError(
            f"{source}: line 1: expected 'type <name>' (e.g. 'type octile'), "
            f"got {lines[0]!r}; {header_form}"
        )
    sizes: dict[str, int] = {}
    for i in (1, 2):
        tokens = header_line(i)
        key = tokens[0].lower() if tokens else ""
        if (
            len(tokens) != 2
            or key not in ("height", "width")
            or key in sizes
            or not tokens[1].isdigit()
            or int(tokens[1]) < 1
        ):
            raise MapFormatError(
                f"{source}: line {i + 1}: expected 'height H' or 'width W' with a positive "
                f"integer (each once), got {lines[i]!r}; {header_form}"
            )
        sizes[key] = int(tokens[1])
    if [t.lower() for t in header_line(3)] != ["map"]:
        raise MapFormatError(
            f"{source}: line 4: expected 'map' before the grid rows, got {lines[3]!r}; "
            f"{header_form}"
        )
    height, width = sizes["height"], sizes["width"]
    _check_size(source, height, width, "lines 2-3: ")
    body = lines[4:]
    while body and not body[-1]:
        body.pop()
    if len(body) != height:
        raise MapFormatError(
            f"{source}: expected {height} map rows after the header (height {height}), "
            f"found {len(body)}"
        )
    allowed = (
        f"passable {', '.join(repr(c) for c in _MOVINGAI_FREE)}; "
        f"blocked {', '.join(repr(c) for c in _MOVINGAI_BLOCKED)}"
    )
    valid = set(_MOVINGAI_FREE + _MOVINGAI_BLOCKED)
    grid = np.zeros((height, width), dtype=bool)
    for r, row in enumerate(body):
        if len(row) != width:
            raise MapFormatError(
                f"{source}: line {r + 5}: map row {r} has length {len(row)}, "
                f"expected {width} (the header's width)"
            )
        if not valid.issuperset(row):
            c = next(j for j, ch in enumerate(row) if ch not in valid)
            raise MapFormatError(
                f"{source}: line {r + 5}: unknown character {row[c]!r} at row {r}, "
                f"column {c}; allowed: {allowed}"
            )
        grid[r] = [ch in _MOVINGAI_BLOCKED for ch in row]
    return MapSpec(GridMap(grid, name=_map_name(source, "movingai")))


def to_movingai(grid_map: GridMap) -> str:
    """Writes a map in the MovingAI `.map` format (`@` blocked, `.` passable).

    Args:
        grid_map: the map to write.

    Returns:
        The `.map` text; `parse_movingai` reads it back to the same obstacles.
    """
    rows = ("".join("@" if v else "." for v in row) for row in grid_map.obstacles)
    header = f"type octile\nheight {grid_map.height}\nwidth {grid_map.width}\nmap\n"
    return header + "\n".join(rows) + "\n"


# --------------------------------------------------------------------------------------------
# ASCII art
# --------------------------------------------------------------------------------------------


def parse_ascii(text: str, source: str = STRING_SOURCE) -> MapSpec:
    """Parses an ASCII-art map, one row per line.

    `.` is free and `#` or `@` a static obstacle. An uppercase letter marks an agent's start
    (`A` is agent 0, `B` agent 1, ...; the letters used must run contiguously from `A`) and the
    matching lowercase letter its goal; both cells are free. Leading and trailing blank lines
    and trailing whitespace on each line are ignored.

    Args:
        text: the map text (`GridMap.to_ascii()` output is valid input).
        source: the file path, or `"<string>"`, for error messages and the map's name.

    Returns:
        The map, with starts and goals as `(N, 2)` `(row, col)` arrays, or None if the text has
        no letters.

    Raises:
        MapFormatError: on an empty map, ragged rows, unknown characters, a letter used twice,
            a start without its goal (or vice versa) or letters that skip one.
    """
    lines = [line.rstrip() for line in text.splitlines()]
    first = 0
    while first < len(lines) and not lines[first]:
        first += 1
    rows = lines[first:]
    while rows and not rows[-1]:
        rows.pop()
    if not rows:
        raise MapFormatError(
            f"{source}: the ASCII map has no rows; allowed cells: {_ASCII_ALLOWED}"
        )
    width = len(rows[0])
    _check_size(source, len(rows), width)
    grid = np.zeros((len(rows), width), dtype=bool)
    starts: dict[str, tuple[int, int]] = {}
    goals: dict[str, tuple[int, int]] = {}
    for r, row in enumerate(rows):
        line_no = first + r + 1
        if len(row) != width:
            raise MapFormatError(
                f"{source}: line {line_no}: row {r} has {len(row)} cells, expected {width} "
                "(the length of row 0); all rows must have the same length"
            )
        for c, ch in enumerate(row):
            if ch in _ASCII_BLOCKED:
                grid[r, c] = True
            elif ch == _ASCII_FREE:
                continue
            elif ch in string.ascii_letters:
                marks, kind = (starts, "start") if ch.isupper() else (goals, "goal")
                if ch in marks:
                    raise MapFormatError(
                        f"{source}: line {line_no}: {ch!r} at row {r}, column {c} repeats the "
                        f"agent {kind} already at (row, col) {marks[ch]}; each letter marks "
                        "one cell"
                    )
                marks[ch] = (r, c)
            else:
                raise MapFormatError(
                    f"{source}: line {line_no}: unknown character {ch!r} at row {r}, "
                    f"column {c}; allowed: {_ASCII_ALLOWED}"
                )
    grid_map = GridMap(grid, name=_map_name(source, "ascii"))
    for upper in sorted(starts):
        if upper.lower() not in goals:
            raise MapFormatError(
                f"{source}: agent start {upper!r} at (row, col) {starts[upper]} has no goal: "
                f"add a {upper.lower()!r} cell"
            )
    for lower in sorted(goals):
        if lower.upper() not in starts:
            raise MapFormatError(
                f"{source}: agent goal {lower!r} at (row, col) {goals[lower]} has no start: "
                f"add a {lower.upper()!r} cell"
            )
    if not starts:
        return MapSpec(grid_map)
    letters = sorted(starts)
    expected = list(string.ascii_uppercase[: len(letters)])
    if letters != expected:
        missing = next(e for e, got in zip(expected, letters, strict=True) if e != got)
        raise MapFormatError(
            f"{source}: agent letters must run contiguously from 'A'; found "
            f"{''.join(letters)!r}, missing {missing!r}"
        )
    return MapSpec(
        grid_map,
        starts=_cells([starts[k] for k in letters]),
        goals=_cells([goals[k.lower()] for k in letters]),
    )
