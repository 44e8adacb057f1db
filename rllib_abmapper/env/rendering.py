"""Pictures of a world state: an ASCII grid for logs and tests, RGB frames and animated GIFs.

Everything here is plain numpy and pillow. Coordinates are `(row, col)` with row 0 at the top.
Inputs are the raw arrays of one time step:

* `static`: `(H, W)` bool, True where a static obstacle stands;
* `agent_pos`, `agent_goals`: `(N, 2)` int cells of the agents and of their goals;
* `agent_status`: `(N,)` int, one of `AGENT_ACTIVE`, `AGENT_REACHED`, `AGENT_TIMED_OUT`;
* `obstacle_pos`: `(M, 2)` int cells of the dynamic obstacles.

Where several units share a cell, agents are drawn over dynamic obstacles, and among agents an
active one over a reached one over a timed-out one. Goals are drawn only on cells where no unit
stands, and only for active agents.
"""

from __future__ import annotations

import functools
import itertools
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

# The renderer's names for the codes of `GridWorld.status` (agent_status.py defines them).
from rllib_abmapper.env.agent_status import ACTIVE as AGENT_ACTIVE
from rllib_abmapper.env.agent_status import REACHED as AGENT_REACHED
from rllib_abmapper.env.agent_status import STATUSES as _STATUSES
from rllib_abmapper.env.agent_status import TIMED_OUT as AGENT_TIMED_OUT

# Drawing order among agents sharing a cell: later statuses in this tuple end up on top.
_STATUS_DRAW_ORDER = (AGENT_TIMED_OUT, AGENT_REACHED, AGENT_ACTIVE)

ASCII_LEGEND = (
    "# static obstacle  . free  O dynamic obstacle  A active agent  * agent at its goal  "
    "x timed-out agent  g goal of an active agent"
)

# --- colours (RGB uint8) ------------------------------------------------------------------------
BACKGROUND_RGB = (245, 245, 245)
STATIC_RGB = (64, 64, 64)
OBSTACLE_RGB = (220, 40, 40)
REACHED_RGB = (46, 160, 67)
TIMED_OUT_RGB = (150, 150, 150)
CHECK_RGB = (255, 255, 255)
# tab20 without its reds, greens and greys, which would be confused with dynamic obstacles,
# agents at their goal and timed-out agents. Agent i gets AGENT_PALETTE[i % len(AGENT_PALETTE)].
AGENT_PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (148, 103, 189),
        (188, 189, 34),
        (23, 190, 207),
        (140, 86, 75),
        (227, 119, 194),
        (174, 199, 232),
        (255, 187, 120),
        (197, 176, 213),
        (219, 219, 141),
        (158, 218, 229),
        (196, 156, 148),
        (247, 182, 210),
    ],
    dtype=np.uint8,
)
_GRID_LINE_SHADE = 0.88  # grid-line pixels are the cell colour times this
_OBSTACLE_TRAIL_ALPHA = 0.5  # opacity of the most recent obstacle trail over the background
_AGENT_TRAIL_ALPHA = 0.35  # likewise for agent trails


# --- validation ---------------------------------------------------------------------------------
def _as_static(static: np.ndarray) -> np.ndarray:
    grid = np.asarray(static)
    if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
        raise ValueError(f"static must be a non-empty (H, W) array, got shape {grid.shape}")
    return grid.astype(bool, copy=False)


def _as_cells(
    name: str, cells: np.ndarray, shape: tuple[int, int], rows: int | None, *, in_grid: bool
) -> np.ndarray:
    """Checks an `(rows, 2)` integer array of cells; with `in_grid`, every cell must be on the map."""
    arr = np.asarray(cells)
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} must have shape ({rows}, 2), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    if in_grid and not _on_grid(arr, shape).all():
        raise ValueError(f"{name} holds cells outside the {shape[0]}x{shape[1]} map")
    return arr


def _as_trails(
    name: str, trails: np.ndarray | None, shape: tuple[int, int], units: int
) -> np.ndarray:
    if trails is None:
        return np.zeros((0, units, 2), dtype=np.int64)
    arr = np.asarray(trails)
    if arr.size == 0 and arr.ndim != 3:
        arr = arr.reshape(0, units, 2)
    if arr.ndim != 3 or arr.shape[1:] != (units, 2):
        raise ValueError(f"{name} must have shape (K, {units}, 2), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


def _on_grid(cells: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bool mask over `cells[..., :]`: True where the cell lies on an `shape` map."""
    return (
        (cells[..., 0] >= 0)
        & (cells[..., 0] < shape[0])
        & (cells[..., 1] >= 0)
        & (cells[..., 1] < shape[1])
    )


def _validate(
    static: np.ndarray,
    agent_pos: np.ndarray,
    agent_goals: np.ndarray,
    agent_status: np.ndarray,
    obstacle_pos: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    grid = _as_static(static)
    shape = (int(grid.shape[0]), int(grid.shape[1]))
    pos = _as_cells("agent_pos", agent_pos, shape, None, in_grid=True)
    n = pos.shape[0]
    goals = _as_cells("agent_goals", agent_goals, shape, n, in_grid=True)
    status = np.asarray(agent_status)
    if status.size == 0:
        status = status.reshape(0)
    if status.shape != (n,):
        raise ValueError(f"agent_status must have shape ({n},), got {status.shape}")
    if status.size and not np.issubdtype(status.dtype, np.integer):
        raise ValueError(f"agent_status must hold integers, got dtype {status.dtype}")
    status = status.astype(np.int64, copy=False)
    if not np.isin(status, _STATUSES).all():
        raise ValueError(f"agent_status values must be in {_STATUSES}, got {np.unique(status)}")
    obstacles = _as_cells("obstacle_pos", obstacle_pos, shape, None, in_grid=True)
    return grid, pos, goals, status, obstacles


def _draw_order(status: np.ndarray) -> np.ndarray:
    """Agent indices sorted so that fancy assignment leaves the top-priority agent of a cell last."""
    rank = np.empty(max(_STATUSES) + 1, dtype=np.int64)
    rank[list(_STATUS_DRAW_ORDER)] = np.arange(len(_STATUS_DRAW_ORDER))
    return np.argsort(rank[status], kind="stable")


# --- ASCII --------------------------------------------------------------------------------------
def render_ascii(
    static: np.ndarray,
    agent_pos: np.ndarray,
    agent_goals: np.ndarray,
    agent_status: np.ndarray,
    obstacle_pos: np.ndarray,
) -> str:
    """Draws one world state as text, one line per map row (see `ASCII_LEGEND`).

    Args:
        static: `(H, W)` bool, True where a static obstacle stands.
        agent_pos: `(N, 2)` int `(row, col)` of each agent.
        agent_goals: `(N, 2)` int goal cell of each agent.
        agent_status: `(N,)` int, `AGENT_ACTIVE`, `AGENT_REACHED` or `AGENT_TIMED_OUT`.
        obstacle_pos: `(M, 2)` int `(row, col)` of each dynamic obstacle.

    Returns:
        `H` lines of `W` characters joined by newlines (none at the end): `#` static obstacle,
        `.` free, `O` dynamic obstacle, `A` active agent, `*` agent at its goal, `x` timed-out
        agent, `g` goal of an active agent where no unit stands.

    Raises:
        ValueError: if an argument has the wrong shape or dtype, a status is unknown, or a cell
            lies outside the map.
    """
    grid, pos, goals, status, obstacles = _validate(
        static, agent_pos, agent_goals, agent_status, obstacle_pos
    )
    chars = np.where(grid, "#", ".").astype("<U1")
    active_goals = goals[status == AGENT_ACTIVE]
    chars[active_goals[:, 0], active_goals[:, 1]] = "g"
    chars[obstacles[:, 0], obstacles[:, 1]] = "O"
    order = _draw_order(status)
    agent_chars = np.array(["A", "*", "x"])  # indexed by status
    chars[pos[order, 0], pos[order, 1]] = agent_chars[status[order]]
    return "\n".join("".join(row) for row in chars)


# --- RGB ----------------------------------------------------------------------------------------
def _templates(cell_px: int) -> dict[str, np.ndarray]:
    """`(cell_px, cell_px)` bool pixel masks of the marker shapes within one cell."""
    p = np.arange(cell_px) + 0.5  # pixel centres
    grid_px = 1 if cell_px >= 4 else 0  # width of the grid line along the top and left edges
    interior = np.zeros((cell_px, cell_px), dtype=bool)
    interior[grid_px:, grid_px:] = True
    half = (cell_px - grid_px) / 2.0
    centre = grid_px + half
    dr = p[:, None] - centre
    dc = p[None, :] - centre
    grid_line = ~interior

    disk = (dr**2 + dc**2 <= (0.95 * half) ** 2) & interior
    cheb = np.maximum(np.abs(dr), np.abs(dc))
    ring_out = 0.7 * half
    ring = cheb <= ring_out
    if cell_px >= 4:
        ring &= cheb > ring_out - max(1.0, cell_px / 8.0)
    ring &= interior

    check = np.zeros_like(interior)
    if cell_px >= 6:
        # A polyline in interior-normalised (x = col, y = row) coordinates, stroked ~1 px wide.
        x = (p[None, :] - grid_px) / (2 * half)
        y = (p[:, None] - grid_px) / (2 * half)
        pts = [(0.22, 0.52), (0.38, 0.68), (0.78, 0.26)]
        dist = np.full((cell_px, cell_px), np.inf)
        for (x0, y0), (x1, y1) in itertools.pairwise(pts):
            sx, sy = x1 - x0, y1 - y0
            t = np.clip(((x - x0) * sx + (y - y0) * sy) / (sx * sx + sy * sy), 0.0, 1.0)
            dist = np.minimum(dist, np.hypot(x - (x0 + t * sx), y - (y0 + t * sy)))
        check = (dist * 2 * half <= max(0.6, cell_px / 14.0)) & disk
    return {"grid": grid_line, "square": interior, "disk": disk, "ring": ring, "check": check}


# Layers a pixel can show, bottom to top, and the per-cell marker bits that switch them on.
(
    _LAYER_CELL,
    _LAYER_GRID,
    _LAYER_OBSTACLE,
    _LAYER_AGENT,
    _LAYER_CHECK,
    _LAYER_GOAL,
    _NUM_LAYERS,
) = range(7)
_MARK_OBSTACLE, _MARK_AGENT, _MARK_CHECK, _MARK_GOAL = 1, 2, 4, 8
_MARKERS = (  # (bit, layer, template), in drawing order
    (_MARK_OBSTACLE, _LAYER_OBSTACLE, "square"),
    (_MARK_AGENT, _LAYER_AGENT, "disk"),
    (_MARK_CHECK, _LAYER_CHECK, "check"),
    (_MARK_GOAL, _LAYER_GOAL, "ring"),
)


@functools.lru_cache(maxsize=8)
def _layer_table(cell_px: int) -> np.ndarray:
    """`(16, cell_px, cell_px)` uint8: the top layer per marker-bit set and pixel in a cell."""
    tpl = _templates(cell_px)
    table = np.full((16, cell_px, cell_px), _LAYER_CELL, dtype=np.uint8)
    table[:, tpl["grid"]] = _LAYER_GRID
    codes = np.arange(16)
    for bit, layer, shape in _MARKERS:
        on = (codes & bit).astype(bool)
        table[on[:, None, None] & tpl[shape][None]] = layer
    table.setflags(write=False)
    return table


def _blend(rgb: np.ndarray, alpha: float) -> np.ndarray:
    """`rgb` laid over the background with opacity `alpha`, as float."""
    bg = np.asarray(BACKGROUND_RGB, dtype=np.float64)
    return bg + alpha * (np.asarray(rgb, dtype=np.float64) - bg)


def render_rgb(
    static: np.ndarray,
    agent_pos: np.ndarray,
    agent_goals: np.ndarray,
    agent_status: np.ndarray,
    obstacle_pos: np.ndarray,
    obstacle_trails: np.ndarray | None = None,
    agent_trails: np.ndarray | None = None,
    cell_px: int = 8,
) -> np.ndarray:
    """Draws one world state as an RGB image, `cell_px` pixels per cell.

    Light background with thin grid lines, dark grey static obstacles, dynamic obstacles as red
    squares, active agents as discs in `AGENT_PALETTE[i % len(AGENT_PALETTE)]`, each active
    agent's goal as a small square ring in its colour (on cells where no unit stands), agents at
    their goal as green discs with a white tick, timed-out agents as grey discs. Trails colour
    whole cells, fading towards the background with age, and never on a cell where a unit stands
    or on a static obstacle; trail cells outside the map (e.g. -1 padding early in an episode)
    are skipped. Fully vectorised: the only Python loops run over trail ages and marker kinds.

    Args:
        static: `(H, W)` bool, True where a static obstacle stands.
        agent_pos: `(N, 2)` int `(row, col)` of each agent.
        agent_goals: `(N, 2)` int goal cell of each agent.
        agent_status: `(N,)` int, `AGENT_ACTIVE`, `AGENT_REACHED` or `AGENT_TIMED_OUT`.
        obstacle_pos: `(M, 2)` int `(row, col)` of each dynamic obstacle.
        obstacle_trails: `(K, M, 2)` int earlier obstacle cells, index 0 the most recent.
        agent_trails: `(K', N, 2)` int earlier agent cells, index 0 the most recent.
        cell_px: side of one cell in pixels, at least 1 (grid lines from 4, ticks from 6).

    Returns:
        `(H * cell_px, W * cell_px, 3)` uint8 array.

    Raises:
        ValueError: if an argument has the wrong shape or dtype, a status is unknown, a unit or
            goal lies outside the map, or `cell_px` is not a positive integer.
    """
    grid, pos, goals, status, obstacles = _validate(
        static, agent_pos, agent_goals, agent_status, obstacle_pos
    )
    if isinstance(cell_px, bool) or not isinstance(cell_px, (int, np.integer)) or cell_px < 1:
        raise ValueError(f"cell_px must be a positive integer, got {cell_px!r}")
    cell_px = int(cell_px)
    h, w = grid.shape
    n, m = pos.shape[0], obstacles.shape[0]
    o_trails = _as_trails("obstacle_trails", obstacle_trails, (h, w), m)
    a_trails = _as_trails("agent_trails", agent_trails, (h, w), n)

    # Per-agent colours by status; `order` draws the top-priority agent of a cell last.
    agent_rgb = AGENT_PALETTE[np.arange(n) % len(AGENT_PALETTE)]
    colours = agent_rgb.copy()
    colours[status == AGENT_REACHED] = REACHED_RGB
    colours[status == AGENT_TIMED_OUT] = TIMED_OUT_RGB
    order = _draw_order(status)

    # Unit layers.
    obstacle_here = np.zeros((h, w), dtype=bool)
    obstacle_here[obstacles[:, 0], obstacles[:, 1]] = True
    agent_here = np.zeros((h, w), dtype=bool)
    agent_here[pos[:, 0], pos[:, 1]] = True
    agent_cell_rgb = np.zeros((h, w, 3), dtype=np.uint8)
    agent_cell_rgb[pos[order, 0], pos[order, 1]] = colours[order]
    top_status = np.full((h, w), -1, dtype=np.int64)
    top_status[pos[order, 0], pos[order, 1]] = status[order]
    check_here = top_status == AGENT_REACHED
    unit_here = obstacle_here | agent_here

    # Goal layer: active agents' goals where no unit stands.
    active = np.flatnonzero(status == AGENT_ACTIVE)
    goal_here = np.zeros((h, w), dtype=bool)
    goal_here[goals[active, 0], goals[active, 1]] = True
    goal_rgb = np.zeros((h, w, 3), dtype=np.uint8)
    goal_rgb[goals[active, 0], goals[active, 1]] = agent_rgb[active]
    goal_here &= ~unit_here

    # Cell colours: background, trails (oldest first so recent ones win), static obstacles.
    cells = np.empty((h, w, 3), dtype=np.float64)
    cells[:] = BACKGROUND_RGB
    paintable = ~(unit_here | grid)
    obstacle_red = np.asarray(OBSTACLE_RGB)
    for age in range(max(o_trails.shape[0], a_trails.shape[0]) - 1, -1, -1):
        for trails, rgb, alpha in (
            (a_trails, agent_rgb, _AGENT_TRAIL_ALPHA),
            (o_trails, obstacle_red[None, :], _OBSTACLE_TRAIL_ALPHA),
        ):
            if age >= trails.shape[0]:
                continue
            fade = alpha * (trails.shape[0] - age) / trails.shape[0]
            at = trails[age]
            ok = _on_grid(at, (h, w))
            r, c = at[ok, 0], at[ok, 1]
            ok2 = paintable[r, c]
            shade = _blend(np.broadcast_to(rgb, (at.shape[0], 3))[ok][ok2], fade)
            cells[r[ok2], c[ok2]] = shade
    cells[grid] = STATIC_RGB

    # Every pixel shows one layer: the topmost whose marker covers it. `_layer_table` gives that
    # layer per (set of markers in the cell, pixel within the cell); one gather does the rest.
    code = (
        obstacle_here.astype(np.uint8) * _MARK_OBSTACLE
        | agent_here.astype(np.uint8) * _MARK_AGENT
        | check_here.astype(np.uint8) * _MARK_CHECK
        | goal_here.astype(np.uint8) * _MARK_GOAL
    )
    layer_rgb = np.empty((_NUM_LAYERS, h, w, 3), dtype=np.uint8)
    layer_rgb[_LAYER_CELL] = np.rint(cells)
    layer_rgb[_LAYER_GRID] = np.rint(cells * _GRID_LINE_SHADE)
    layer_rgb[_LAYER_OBSTACLE] = OBSTACLE_RGB
    layer_rgb[_LAYER_AGENT] = agent_cell_rgb
    layer_rgb[_LAYER_CHECK] = CHECK_RGB
    layer_rgb[_LAYER_GOAL] = goal_rgb
    layer = _layer_table(cell_px)[code]  # (H, W, cell_px, cell_px)
    flat = layer.astype(np.intp) * (h * w) + np.arange(h * w).reshape(h, w, 1, 1)
    img = np.take(layer_rgb.reshape(-1, 3), flat.transpose(0, 2, 1, 3), axis=0)
    return img.reshape(h * cell_px, w * cell_px, 3)


# --- GIF ----------------------------------------------------------------------------------------
def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 8.0) -> None:
    """Writes RGB frames as an endlessly looping animated GIF, creating parent folders.

    Pillow folds a frame identical to the one before it into that frame's duration, so the file
    may hold fewer frames than given while playing for the same time.

    Args:
        frames: `(H, W, 3)` uint8 images, all of one shape (e.g. from `render_rgb`).
        path: where to write the file.
        fps: frames per second, > 0 (GIF timing has a resolution of 10 ms).

    Raises:
        ValueError: if `frames` is empty, the frames differ in shape or are not `(H, W, 3)`
            uint8, or `fps` is not positive.
    """
    arrays = [np.asarray(f) for f in frames]
    if not arrays:
        raise ValueError("frames must not be empty")
    first = arrays[0].shape
    if len(first) != 3 or first[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) images, got shape {first}")
    for i, frame in enumerate(arrays):
        if frame.shape != first:
            raise ValueError(
                f"frames must share one shape: frame 0 is {first}, frame {i} is {frame.shape}"
            )
        if frame.dtype != np.uint8:
            raise ValueError(f"frames must be uint8, frame {i} is {frame.dtype}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.ascontiguousarray(frame)) for frame in arrays]
    images[0].save(
        out,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(10, round(1000.0 / fps)),
        loop=0,
    )
