"""Golden episodes: the world's step reproduces, bit for bit, what it produced before it was sped up.

Each case plays a few episodes of one setting with a learned-like action stream (LRA*, with one
action in ten replaced by a random one so that every collision rule fires) and hashes, at the reset
and at every step, every agent's and obstacle's cell, the observation windows and vectors
(values, shape, dtype), the rewards, arrivals, time-outs, end flags, statuses and waiting counts,
and at the end the metrics. The expected digests were computed from the code before the env step
was made cheaper (the main checkout at commit 30113cc, issue 19) with

    PYTHONPATH=/work/main python tests/env/test_step_golden.py

which prints the `GOLDEN` table below; any change of the step rules, the random streams or the
observations changes a digest. A change that is meant to alter episodes must say so and
regenerate the table.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest

from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.policies.lra_star import LRAStarPolicy

#: Steps hashed per episode at most (long enough for most agents to arrive on crowded I).
MAX_STEPS = 120
SEEDS = (3, 11)
RANDOM_SHARE = 0.1

CASES: dict[str, dict[str, Any]] = {
    "crowded_1": {"scenario": "crowded_1"},
    "quick_start": {
        "scenario": "crowded_1",
        "agent_conflicts": "yield",
        "route_planning": "around_finished",
        "rewards": {"scale": 0.1, "static_collision": -0.5, "oscillation": 0.0},
    },
    "yield": {"scenario": "crowded_1", "agent_conflicts": "yield"},
    "pibt": {"scenario": "crowded_1", "agent_conflicts": "pibt", "observe_waiting": True},
    "forecast": {"scenario": "crowded_1", "forecast_steps": 3},
    "lifelong": {"scenario": "crowded_1", "tasks": "lifelong", "horizon": 60},
    "forbid_corners": {"scenario": "crowded_1", "diagonal_corners": "forbid"},
    "vanish": {"scenario": "crowded_1", "finished_agents": "vanish", "budget_factor": 1.5},
    "maze": {
        "scenario": "crowded_1",
        "map_generator": "maze",
        "map_height": 21,
        "map_width": 21,
        "num_agents": 20,
        "num_dynamic_obstacles": 10,
    },
    "reference_obs": {"scenario": "crowded_1", "observation": "reference", "trail_length": 2},
    "long_trails": {"scenario": "tiny", "obs_radius": 3, "trail_length": 8, "guidance_length": 9},
    "no_trails": {"scenario": "crowded_1", "trail_length": 0, "rewards": {"progress": 0.5}},
    "four_connected": {"scenario": "crowded_1", "connectivity": 4, "start_placement": "centre"},
    "crowded_3": {"scenario": "crowded_3"},
}


def _feed(digest: Any, *arrays: Any) -> None:
    for a in arrays:
        a = np.asarray(a)
        digest.update(f"{a.dtype}{a.shape}".encode())
        digest.update(np.ascontiguousarray(a).tobytes())


def _golden_actions(world: GridWorld, policy: LRAStarPolicy, noise: Any) -> np.ndarray:
    """LRA*'s actions for the world, one in `1 / RANDOM_SHARE` replaced by a random one."""
    actions = policy.act(world)
    swap = noise.random(world.num_agents) < RANDOM_SHARE
    return np.where(swap, noise.integers(0, world.num_actions, world.num_agents), actions)


def episode_digest(config: dict[str, Any], seed: int) -> str:
    """A 16-hex-digit digest of one episode of `config` (module docstring)."""
    world = GridWorld(config)
    policy = LRAStarPolicy(seed=seed)
    noise = np.random.default_rng([seed, 7])
    digest = hashlib.sha256()
    grid, vector = world.reset(seed=seed)
    _feed(digest, world.cells, world.obstacle_cells, grid, vector)
    for _ in range(MAX_STEPS):
        if world.episode_over:
            break
        out = world.step(_golden_actions(world, policy, noise))
        _feed(digest, world.cells, world.obstacle_cells, out.grid, out.vector, out.rewards)
        _feed(digest, out.reached, out.timed_out, world.status, world.waiting)
        digest.update(f"{out.terminated}{out.truncated}".encode())
    digest.update(repr(sorted(world.metrics().items())).encode())
    return digest.hexdigest()[:16]


GOLDEN: dict[str, tuple[str, ...]] = {
    "crowded_1": ("183f2309d5179617", "30790683f3384d58"),
    "crowded_3": ("809e249fd5c307ed", "49506e80a3d6748a"),
    "forbid_corners": ("9261f86770a7f31a", "f5c3fa6a3e43cdd2"),
    "forecast": ("8cf8777d457d55b5", "eec9a87f42d6a846"),
    "four_connected": ("c6620f350fb1c43f", "d569ac4dfd07c45c"),
    "lifelong": ("0e36b24df5a853b7", "6b796e70e8d257fa"),
    "long_trails": ("bb13c017bc547a6e", "8351e79b83b66c6b"),
    "maze": ("79ae961d61aa58d3", "bfd7d0136cf82f33"),
    "no_trails": ("2f902bc1c16ddcb2", "9e76007490f7cdf0"),
    "pibt": ("6114892f670695b7", "e187767006ae15c8"),
    "quick_start": ("d1b2d65aafb9f75a", "4e660e1a40712c12"),
    "reference_obs": ("080870fbef539307", "30965a2f7d9793f1"),
    "vanish": ("3e63a89b2e9b22ae", "8ade8e5a5d610a88"),
    "yield": ("ba7f6fb29b4c9cd8", "bc42079f0b1f7ea1"),
}


# crowded III (175 agents, about 7 s on a busy 2-core machine) runs with the full suite only.
@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=pytest.mark.slow) if c == "crowded_3" else c for c in sorted(CASES)],
)
def test_episodes_match_the_recorded_digests(case):
    got = tuple(episode_digest(CASES[case], seed) for seed in SEEDS)
    assert got == GOLDEN[case]


@pytest.mark.parametrize("case", sorted(c for c in CASES if c != "crowded_3"))
def test_skipping_finished_rows_keeps_every_episode(case):
    # `observe_finished = False` (what evaluation sets for an AB-Mapper checkpoint) builds only
    # active agents' rows: the same episode, the same live rows, zeros for finished agents.
    seed = SEEDS[0]
    full, lean = GridWorld(CASES[case]), GridWorld(CASES[case])
    lean.observe_finished = False
    full.reset(seed=seed)
    lean.reset(seed=seed)
    policy, noise = LRAStarPolicy(seed=seed), np.random.default_rng([seed, 7])
    finished_seen = False
    for _ in range(MAX_STEPS):
        if full.episode_over:
            break
        actions = _golden_actions(full, policy, noise)
        a, b = full.step(actions), lean.step(actions)
        np.testing.assert_array_equal(lean.cells, full.cells)
        np.testing.assert_array_equal(lean.obstacle_cells, full.obstacle_cells)
        np.testing.assert_array_equal(b.rewards, a.rewards)
        assert (b.terminated, b.truncated) == (a.terminated, a.truncated)
        live = full.active
        finished_seen |= not live.all()
        for got, expected in ((b.grid, a.grid), (b.vector, a.vector)):
            assert got.shape == expected.shape and got.strides == expected.strides
            np.testing.assert_array_equal(got[live], expected[live])
            assert not got[~live].any()
    assert lean.episode_over == full.episode_over
    np.testing.assert_equal(lean.metrics(), full.metrics())
    assert finished_seen or case == "lifelong"  # lifelong agents never finish


if __name__ == "__main__":
    print("GOLDEN: dict[str, tuple[str, ...]] = {")
    for name in sorted(CASES):
        digests = ", ".join(f'"{episode_digest(CASES[name], s)}"' for s in SEEDS)
        print(f'    "{name}": ({digests}),', flush=True)
    print("}")
