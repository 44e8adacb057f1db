from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from rllib_abmapper.env.rendering import (
    AGENT_ACTIVE,
    AGENT_PALETTE,
    AGENT_REACHED,
    AGENT_TIMED_OUT,
    ASCII_LEGEND,
    BACKGROUND_RGB,
    OBSTACLE_RGB,
    REACHED_RGB,
    STATIC_RGB,
    TIMED_OUT_RGB,
    render_ascii,
    render_rgb,
    write_gif,
)

PX = 8


def _world():
    """A 4x5 map; see `test_ascii_exact` for the picture."""
    static = np.zeros((4, 5), dtype=bool)
    static[0, 2] = static[1, 2] = static[3, 0] = True
    agent_pos = np.array([[0, 0], [1, 3], [3, 1], [2, 1]])
    agent_goals = np.array([[2, 4], [1, 3], [0, 4], [0, 3]])
    agent_status = np.array([AGENT_ACTIVE, AGENT_REACHED, AGENT_TIMED_OUT, AGENT_ACTIVE], np.int8)
    obstacle_pos = np.array([[0, 3], [2, 2]])
    return static, agent_pos, agent_goals, agent_status, obstacle_pos


def _cell(img: np.ndarray, r: int, c: int) -> np.ndarray:
    return img[r * PX : (r + 1) * PX, c * PX : (c + 1) * PX]


def _centre(img: np.ndarray, r: int, c: int) -> np.ndarray:
    return img[r * PX + PX // 2, c * PX + PX // 2].astype(int)


def _has_colour(cell: np.ndarray, rgb) -> bool:
    return bool((cell == np.asarray(rgb, dtype=np.uint8)).all(axis=-1).any())


def test_ascii_exact():
    # Agent 2's goal (0, 4) is not drawn (timed out); agent 3's goal (0, 3) is under an obstacle.
    expected = "A.#O.\n..#*.\n.AO.g\n#x..."
    assert render_ascii(*_world()) == expected
    assert "\n" not in ASCII_LEGEND
    for ch in "#.OA*xg":
        assert ch in ASCII_LEGEND


def test_ascii_stacking_order():
    static = np.zeros((1, 3), dtype=bool)
    pos = np.array([[0, 0], [0, 0], [0, 1], [0, 1]])
    goals = np.array([[0, 2], [0, 2], [0, 2], [0, 2]])
    status = np.array([AGENT_ACTIVE, AGENT_REACHED, AGENT_TIMED_OUT, AGENT_REACHED], np.int8)
    # Active over reached over timed-out; agents over dynamic obstacles.
    assert render_ascii(static, pos, goals, status, np.array([[0, 1]])) == "A*g"
    empty = np.zeros((0, 2), dtype=np.int64)
    assert render_ascii(static, empty, empty, np.zeros(0, np.int8), empty) == "..."


def test_rgb_shape_dtype_and_small_cells():
    world = _world()
    img = render_rgb(*world, cell_px=PX)
    assert img.shape == (4 * PX, 5 * PX, 3)
    assert img.dtype == np.uint8
    for px in (1, 3):
        assert render_rgb(*world, cell_px=px).shape == (4 * px, 5 * px, 3)


def test_rgb_cells():
    img = render_rgb(*_world(), cell_px=PX)
    assert (_centre(img, 0, 2) == STATIC_RGB).all()
    assert (_centre(img, 1, 1) == BACKGROUND_RGB).all()
    red = _centre(img, 2, 2)
    assert red[0] > red[1] + 100 and red[0] > red[2] + 100
    # Timed-out agent: grey disc.
    assert (_centre(img, 3, 1) == TIMED_OUT_RGB).all()
    # Reached agent: green.
    assert _has_colour(_cell(img, 1, 3), REACHED_RGB)
    # Active agents in distinct palette colours.
    assert (_centre(img, 0, 0) == AGENT_PALETTE[0]).all()
    assert (_centre(img, 2, 1) == AGENT_PALETTE[3]).all()
    # Agent 0's goal is a ring in its colour; the timed-out agent's goal is not drawn.
    assert _has_colour(_cell(img, 2, 4), AGENT_PALETTE[0])
    assert not _has_colour(_cell(img, 0, 4), TIMED_OUT_RGB)
    assert len({tuple(c) for c in AGENT_PALETTE}) == len(AGENT_PALETTE)
    for rgb in (OBSTACLE_RGB, REACHED_RGB, TIMED_OUT_RGB):
        assert tuple(rgb) not in {tuple(c) for c in AGENT_PALETTE}


def test_rgb_trails():
    static, pos, goals, status, obstacles = _world()
    # Obstacle 0 was at (1, 4) one step ago and at (2, 3) before; obstacle 1 was under agent 3.
    obstacle_trails = np.array([[[1, 4], [2, 1]], [[2, 3], [-1, -1]]])
    agent_trails = np.array([[[1, 0], [1, 3], [3, 2], [2, 0]]])
    img = render_rgb(
        static, pos, goals, status, obstacles, obstacle_trails, agent_trails, cell_px=PX
    )
    plain = render_rgb(static, pos, goals, status, obstacles, cell_px=PX)
    obstacle = _centre(img, 0, 3)
    recent, older = _centre(img, 1, 4), _centre(img, 2, 3)
    assert recent.sum() > obstacle.sum()  # lighter than the obstacle
    assert recent[0] > recent[1] and recent[0] > recent[2]  # still reddish
    assert older.sum() > recent.sum()  # fades with age
    assert older.sum() < sum(BACKGROUND_RGB)
    # A trail never paints a cell where a unit stands.
    assert (_cell(img, 2, 1) == _cell(plain, 2, 1)).all()
    # Agent trails show as a faint version of the agent's colour.
    faint = _centre(img, 1, 0)
    assert not (faint == BACKGROUND_RGB).all()
    assert faint.sum() > int(AGENT_PALETTE[0].astype(int).sum())


def test_rgb_validation():
    static, pos, goals, status, obstacles = _world()
    with pytest.raises(ValueError, match="static"):
        render_rgb(static[0], pos, goals, status, obstacles)
    with pytest.raises(ValueError, match="agent_pos"):
        render_rgb(static, pos[:, :1], goals, status, obstacles)
    with pytest.raises(ValueError, match="agent_pos"):
        render_rgb(static, pos + 10, goals, status, obstacles)
    with pytest.raises(ValueError, match="agent_goals"):
        render_rgb(static, pos, goals[:3], status, obstacles)
    with pytest.raises(ValueError, match="agent_status"):
        render_rgb(static, pos, goals, status[:2], obstacles)
    with pytest.raises(ValueError, match="agent_status"):
        render_rgb(static, pos, goals, np.array([0, 1, 2, 7]), obstacles)
    with pytest.raises(ValueError, match="obstacle_pos"):
        render_rgb(static, pos, goals, status, obstacles.ravel())
    with pytest.raises(ValueError, match="obstacle_trails"):
        render_rgb(static, pos, goals, status, obstacles, obstacle_trails=np.zeros((2, 3, 2), int))
    with pytest.raises(ValueError, match="agent_trails"):
        render_rgb(static, pos, goals, status, obstacles, agent_trails=np.zeros((2, 2), int))
    with pytest.raises(ValueError, match="cell_px"):
        render_rgb(static, pos, goals, status, obstacles, cell_px=0)
    with pytest.raises(ValueError, match="agent_goals"):
        render_ascii(static, pos, goals[:, ::-1][:2], status, obstacles)


def test_write_gif(tmp_path):
    base = render_rgb(*_world(), cell_px=4)
    frames = [base, 255 - base, np.zeros_like(base)]
    path = tmp_path / "nested" / "dir" / "episode.gif"
    write_gif(frames, path, fps=5)
    with Image.open(path) as gif:
        assert gif.n_frames == 3
        assert gif.size == (base.shape[1], base.shape[0])
        assert gif.info["duration"] == 200
    with pytest.raises(ValueError, match="empty"):
        write_gif([], tmp_path / "empty.gif")
    with pytest.raises(ValueError, match="shape"):
        write_gif([base, base[:-4]], tmp_path / "mixed.gif")
