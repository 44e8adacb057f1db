"""Invariants of every scenario preset over seeded, partly greedy random rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from rllib_abmapper.env.config import SCENARIOS
from rllib_abmapper.env.grid_world import REACHED, GridWorld

PRESETS = sorted(SCENARIOS)
EPISODES = 2
# Action toward a (drow, dcol) sign pair.
TOWARD = {(0, 0): 0, (-1, 0): 1, (0, 1): 2, (1, 0): 3, (0, -1): 4}
TOWARD |= {(-1, 1): 5, (1, 1): 6, (1, -1): 7, (-1, -1): 8}

_WORLDS: dict[str, GridWorld] = {}


def preset_world(name: str) -> GridWorld:
    """One shared world per preset (the big maps take a moment to build)."""
    if name not in _WORLDS:
        _WORLDS[name] = GridWorld({"scenario": name, "seed": 11})
    return _WORLDS[name]


def policy(rng: np.random.Generator, vector: np.ndarray, num_actions: int) -> np.ndarray:
    """Mostly toward the sub-goal (default vector: drow/3, dcol/3 first), sometimes random."""
    signs = np.sign(np.rint(vector[:, :2] * 3)).astype(int)
    if num_actions == 5:  # 4-connected: one axis at a time
        signs[signs[:, 0] != 0, 1] = 0
    greedy = np.array([TOWARD[(int(r), int(c))] for r, c in signs])
    random = rng.integers(0, num_actions, len(vector))
    return np.where(rng.random(len(vector)) < 0.7, greedy, random)


def flat_positions(world: GridWorld) -> np.ndarray:
    rows, cols = world.positions.T
    return rows * world.grid_map.width + cols


def check_state(world: GridWorld) -> None:
    gm = world.grid_map
    static = gm.obstacles.ravel()
    agents = flat_positions(world)
    blocking = agents if world.config.finished_agents == "block" else agents[world.active]
    obstacles = world.obstacles.pos
    units = np.concatenate([blocking, obstacles])
    assert np.unique(units).size == units.size, "two units share a cell"
    for cells in (agents, obstacles):
        assert ((cells >= 0) & (cells < gm.num_cells)).all()
        assert not static[cells].any(), "a unit stands on a static obstacle"
    rows, cols = world.positions.T
    assert ((rows >= 0) & (rows < gm.height) & (cols >= 0) & (cols < gm.width)).all()


def diagonal_key(src: np.ndarray, dst: np.ndarray) -> tuple[int, int, bool] | None:
    """The 2x2 block a diagonal move cuts and which diagonal it takes (None if straight)."""
    (r0, c0), (r1, c1) = src, dst
    if r0 == r1 or c0 == c1:
        return None
    return (min(r0, r1), min(c0, c1), (r1 - r0) == (c1 - c0))


def check_step(
    world: GridWorld,
    agents_before: np.ndarray,
    was_active: np.ndarray,
    obstacles_before: np.ndarray,
    actions: np.ndarray,
    collisions_before: float,
) -> None:
    """The step rules, as invariants: no agent entered a cell held at the previous step by a
    unit, nor one an obstacle entered, nor crossed another unit's diagonal; every failed move
    of an active agent counts exactly one collision."""
    cfg = world.config
    agents_after = world.positions
    obstacles_after = world.obstacle_positions
    held = {tuple(p) for p in obstacles_before.tolist()} | {
        tuple(p) for p in obstacles_after.tolist()
    }
    blocking = was_active if cfg.finished_agents == "vanish" else np.ones_like(was_active)
    held |= {tuple(p) for p in agents_before[blocking].tolist()}
    moved = (agents_after != agents_before).any(axis=1)
    for i in np.flatnonzero(moved):
        assert tuple(agents_after[i].tolist()) not in held, f"agent {i} entered a held cell"
    keys: set[tuple[int, int, bool]] = set()
    for before, after in ((agents_before, agents_after), (obstacles_before, obstacles_after)):
        for src, dst in zip(before, after, strict=True):
            key = diagonal_key(src, dst)
            if key is not None:
                keys.add(key)
    for r, c, main in keys:
        assert (r, c, not main) not in keys, "two units crossed diagonally"
    failed = was_active & (actions != 0) & ~moved
    assert collision_total(world) - collisions_before == failed.sum()


def collision_total(world: GridWorld) -> float:
    m = world.metrics()
    return m["static_collisions"] + m["dynamic_collisions"] + m["agent_collisions"]


def rollout(world: GridWorld, seed: int, action_seed: int) -> dict[str, list[np.ndarray]]:
    """One episode; checks the invariants each step and returns what happened."""
    rng = np.random.default_rng(action_seed)
    grid, vector = world.reset(seed=seed)
    record: dict[str, list[np.ndarray]] = {k: [] for k in ("pos", "obst", "rew", "grid", "vec")}
    record["grid"].append(grid)
    record["vec"].append(vector)
    check_state(world)
    done = False
    while not done:
        before = world.positions.copy()
        was_active = world.active.copy()
        obstacles_before = world.obstacle_positions.copy()
        collisions_before = collision_total(world)
        actions = policy(rng, vector, world.num_actions)
        out = world.step(actions)
        vector = out.vector
        check_state(world)
        check_step(world, before, was_active, obstacles_before, actions, collisions_before)
        moved = np.abs(world.positions - before).max(axis=1)
        assert (moved <= 1).all()
        assert (moved[~was_active] == 0).all(), "a finished agent moved"
        assert (out.rewards[~was_active] == 0).all()
        assert out.grid.dtype == np.float32 and out.vector.dtype == np.float32
        assert np.isfinite(out.grid).all() and np.isfinite(out.vector).all()
        assert world.t <= world.max_steps
        for key, value in (
            ("pos", world.positions.copy()),
            ("obst", world.obstacle_positions.copy()),
            ("rew", out.rewards),
            ("grid", out.grid),
            ("vec", out.vector),
        ):
            record[key].append(value)
        done = out.terminated or out.truncated
    return record


@pytest.mark.parametrize("name", PRESETS)
def test_rollouts_keep_units_apart_and_off_static_cells(name):
    world = preset_world(name)
    arrived = 0
    for episode in range(EPISODES):
        rollout(world, seed=100 + episode, action_seed=episode)
        arrived += int((world.status == REACHED).sum())
    assert arrived > 0, "the rollout policy should bring some agents home"


@pytest.mark.parametrize("name", PRESETS)
def test_lifelong_rollouts_keep_the_rules_and_give_new_goals(name):
    world = GridWorld({"scenario": name, "seed": 11, "tasks": "lifelong", "horizon": 40})
    goals = 0
    for episode in range(EPISODES):
        record = rollout(world, seed=100 + episode, action_seed=episode)
        assert len(record["pos"]) == 40  # one row per step: it ends at the horizon
        assert world.active.all()
        goals += world.metrics()["goals_reached"]
    assert goals > world.num_agents, "the rollout policy should reach several goals per agent"


def test_rollouts_in_vanish_mode_keep_active_units_apart():
    world = GridWorld({"scenario": "tiny", "seed": 3, "finished_agents": "vanish"})
    for episode in range(3):
        rollout(world, seed=episode, action_seed=episode)


def test_rollouts_in_four_connected_mode():
    world = GridWorld({"scenario": "crowded_1", "seed": 3, "connectivity": 4})
    for episode in range(2):
        record = rollout(world, seed=episode, action_seed=episode)
        steps = np.abs(np.diff(np.stack(record["pos"]), axis=0)).sum(axis=2)
        assert (steps <= 1).all()


@pytest.mark.parametrize("name", PRESETS)
def test_same_seed_same_episode_and_another_seed_differs(name):
    first = rollout(GridWorld({"scenario": name, "seed": 4}), seed=21, action_seed=5)
    again = rollout(GridWorld({"scenario": name, "seed": 4}), seed=21, action_seed=5)
    same_world = rollout(preset_world(name), seed=21, action_seed=5)
    for other in (again, same_world):
        assert first.keys() == other.keys()
        for key in first:
            assert len(first[key]) == len(other[key])
            for a, b in zip(first[key], other[key], strict=True):
                np.testing.assert_array_equal(a, b)
    different = rollout(preset_world(name), seed=22, action_seed=5)
    assert not (
        len(different["pos"]) == len(first["pos"])
        and all(np.array_equal(a, b) for a, b in zip(first["pos"], different["pos"], strict=True))
    )


@pytest.mark.parametrize("name", PRESETS)
def test_constructor_seed_drives_resets_without_a_seed(name):
    a = GridWorld({"scenario": name, "seed": 9})
    b = GridWorld({"scenario": name, "seed": 9})
    c = GridWorld({"scenario": name, "seed": 10})
    starts = []
    for world in (a, b, c):
        world.reset()
        starts.append((world.positions.copy(), world.goal_positions.copy()))
    np.testing.assert_array_equal(starts[0][0], starts[1][0])
    np.testing.assert_array_equal(starts[0][1], starts[1][1])
    assert not np.array_equal(starts[0][1], starts[2][1])


def check_tasks(world: GridWorld) -> None:
    starts, goals = world.positions, world.goal_positions
    n = world.num_agents
    flat_s, flat_g = flat_positions(world), world.goals
    assert np.unique(flat_s).size == n, "starts not distinct"
    assert np.unique(flat_g).size == n, "goals not distinct"
    assert (flat_s != flat_g).all(), "an agent starts on its own goal"
    static = world.grid_map.obstacles.ravel()
    assert not static[flat_s].any() and not static[flat_g].any()
    assert (world.initial_distance >= 1).all()
    assert (world.initial_distance < world.grid_map.num_cells).all(), "unreachable goal"
    cfg = world.config
    if cfg.start_placement == "near_goal":
        cheb = np.abs(starts - goals).max(axis=1)
        assert (cheb <= cfg.goal_range).all()


@pytest.mark.parametrize("name", PRESETS)
def test_every_reset_draws_feasible_distinct_tasks(name):
    world = preset_world(name)
    seen = set()
    for s in range(15):
        world.reset(seed=1000 + s)
        check_tasks(world)
        seen.add(world.goals.tobytes())
        if world.obstacles.count:
            units = np.concatenate([flat_positions(world), world.obstacles.pos])
            assert np.unique(units).size == units.size
    assert len(seen) == 15


def test_crowded_2_starts_cluster_in_the_centre():
    world = preset_world("crowded_2")
    cfg = world.config
    assert cfg.start_placement == "centre" and cfg.centre_fraction == 0.5
    h, w = world.grid_map.height, world.grid_map.width
    assert (h, w) == (20, 20)
    goal_spread = []
    for s in range(20):
        world.reset(seed=s)
        rows, cols = world.positions.T
        # The central half of each side: rows and columns 5..14.
        assert rows.min() >= 5 and rows.max() <= 14
        assert cols.min() >= 5 and cols.max() <= 14
        goal_spread.append(np.abs(world.goal_positions - 9.5).max(axis=1).max())
    assert max(goal_spread) > 5  # goals are not confined to the centre


@pytest.mark.parametrize("goal_range", [1, 2, 4])
def test_near_goal_starts_respect_a_custom_goal_range(goal_range):
    world = GridWorld({"scenario": "crowded_1", "seed": 2, "goal_range": goal_range})
    for s in range(5):
        world.reset(seed=s)
        check_tasks(world)


def test_centre_placement_goals_distinct_on_a_nearly_full_map():
    world = GridWorld(
        {
            "map_ascii": "....",
            "num_agents": 3,
            "num_dynamic_obstacles": 0,
            "start_placement": "centre",
            "centre_fraction": 1.0,
            "seed": 0,
        }
    )
    for s in range(200):
        world.reset(seed=s)
        assert np.unique(world.goals).size == 3, f"seed {s}: goals {world.goals.tolist()}"
