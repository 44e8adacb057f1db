"""Distance tables shared by every world on a map, on maps too large to keep every free cell's.

`shared_oracle` gives all worlds on one map in a process one `DistanceOracle`. When its cache cannot
hold every free cell's table (maps above about 90 x 90 free cells at the default 512 MiB), computing
a new goal's table recycles rows of goals not in use. Rows another world (or the same world's other
units) still reads must survive that, wherever they sit: every world's agents and obstacles must
read the distances of their own goals at every step, as a fresh oracle computes them.

The tests shrink the shared cache (`SHARED_CACHE_BYTES`) so that a 30 x 30 map already overflows it:
the same code path as a 200 x 200 map at the default size, at a test's cost.
"""

from __future__ import annotations

import numpy as np
import pytest

from rllib_abmapper.env import distance_fields
from rllib_abmapper.env.distance_fields import DistanceOracle
from rllib_abmapper.env.grid_world import GridWorld

# A 30 x 30 random map: 720 free cells, far more than the 64 rows a tiny cache holds.
CONFIG = {
    "scenario": "crowded_1",
    "map_generator": "random",
    "map_height": 30,
    "map_width": 30,
    "obstacle_density": 0.2,
    "map_seed": 8,
    "num_agents": 16,
    "num_dynamic_obstacles": 12,
}


@pytest.fixture
def small_shared_cache(monkeypatch):
    """Shared oracles of at most 64 rows (the floor), in a registry of this test's own."""
    monkeypatch.setattr(distance_fields, "_SHARED", {})
    monkeypatch.setattr(distance_fields, "SHARED_CACHE_BYTES", 1)


def wrong_rows(world: GridWorld, fresh: DistanceOracle) -> list[str]:
    """Which of the world's agents and obstacles read another goal's distances than their own."""
    cells = np.arange(world.grid_map.num_cells)
    wrong = []
    # What the agents read: their routes (static ones, the shared rows themselves) and, for
    # routes re-planned around finished agents, the shared rows they fall back on.
    static = world.routes.mode == "static"
    seen = world.route_distance(np.broadcast_to(cells, (world.num_agents, cells.size)))
    for i, goal in enumerate(world.goals):
        expected = fresh.distance(int(goal))
        shared = world.oracle.dist[world.routes.slots[i]]
        read = seen[i] if static else expected
        if not (np.array_equal(shared, expected) and np.array_equal(read, expected)):
            wrong.append(f"agent {i}")
    obstacles = world.obstacles
    for j, goal in enumerate(obstacles.goal):
        row = int(obstacles.slot[j])
        if not np.array_equal(world.oracle.dist[row], fresh.distance(int(goal))):
            wrong.append(f"obstacle {j}")
    return wrong


def test_the_tiny_cache_cannot_hold_the_map(small_shared_cache):
    world = GridWorld({**CONFIG, "seed": 0})
    assert not world.oracle.fits_all_goals()


@pytest.mark.parametrize(
    ("count", "extra"),
    [
        (2, {}),
        # 4 x 28 goals in use: more than the 64 rows, so the cache must grow.
        (4, {}),
        (2, {"route_planning": "around_finished"}),
        # Lifelong agents take new goals mid-episode.
        (2, {"tasks": "lifelong", "horizon": 30}),
    ],
)
def test_worlds_on_one_map_keep_their_distances_through_each_others_resets(
    small_shared_cache, count, extra
):
    worlds = [GridWorld({**CONFIG, **extra, "seed": seed}) for seed in range(1, count + 1)]
    assert all(w.oracle is worlds[0].oracle for w in worlds)  # one oracle for the map
    fresh = DistanceOracle(worlds[0].grid_map, worlds[0].config.connectivity)
    rng = np.random.default_rng(0)
    for world in worlds:
        world.reset(seed=int(rng.integers(1000)))
    for turn in range(40):
        world = worlds[turn % count]
        if turn % 3 == 0 or world.episode_over:
            world.reset(seed=int(rng.integers(1000)))
        else:
            for _ in range(int(rng.integers(1, 6))):
                if not world.episode_over:
                    world.step(rng.integers(0, world.num_actions, world.num_agents))
        for k, other in enumerate(worlds):
            assert wrong_rows(other, fresh) == [], f"world {k} after turn {turn}"
    # Four worlds pin more rows than the 64 the cache started with: it grew, and only as far as
    # the rows in use need (far fewer than the map's free cells).
    rows = worlds[0].oracle.dist.shape[0]
    assert rows < worlds[0].grid_map.free_cells.size // 2
    assert count < 4 or rows > 64


def test_one_world_keeps_its_agents_distances_while_its_obstacles_draw_new_goals(
    small_shared_cache,
):
    world = GridWorld({**CONFIG, "seed": 3})
    fresh = DistanceOracle(world.grid_map, world.config.connectivity)
    rng = np.random.default_rng(1)
    world.reset(seed=5)
    for step in range(60):
        if world.episode_over:
            world.reset(seed=step)
        world.step(rng.integers(0, world.num_actions, world.num_agents))
        assert wrong_rows(world, fresh) == [], f"step {step}"
