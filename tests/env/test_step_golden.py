"""Golden episodes: the world's step reproduces, bit for bit, what it produced before it was sped up.

Each case plays a few episodes of one setting with a learned-like action stream (LRA*, with one
action in ten replaced by a random one so that every collision rule fires) and hashes, at the reset
and at every step, every agent's and obstacle's cell, the observation windows and vectors
(values, shape, dtype), the rewards, arrivals, time-outs, end flags, statuses and waiting counts,
and at the end the metrics, floats rounded to `DECIMALS` (last-bit float noise does not count). The expected
digests were first computed from the code before the env step was made cheaper (commit 30113cc,
issue 19), then again, with the rounding, from main at 949a8e1 (2026-12-21) on an AMD EPYC (AVX2)
machine where main's own code no longer matched the first table (cause not found: numpy 2.3.5
and 2.4.6 agree there, and so does numpy with its AVX2 loops switched off), with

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


#: Decimals floats are rounded to before hashing, so that noise in their last bits (a reduction
#: summed in another order on another CPU) cannot fail the test; a rule change moves values by
#: far more than 1e-9.
DECIMALS = 9


def _portable(a: np.ndarray) -> np.ndarray:
    """Floats rounded to `DECIMALS` (as float64, the dtype still hashed), the rest unchanged."""
    return np.round(a.astype(np.float64), DECIMALS) if a.dtype.kind == "f" else a


def _feed(digest: Any, *arrays: Any) -> None:
    for a in arrays:
        a = np.asarray(a)
        digest.update(f"{a.dtype}{a.shape}".encode())
        digest.update(np.ascontiguousarray(_portable(a)).tobytes())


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
    metrics = {k: round(float(v), DECIMALS) for k, v in world.metrics().items()}
    digest.update(repr(sorted(metrics.items())).encode())
    return digest.hexdigest()[:16]


GOLDEN: dict[str, tuple[str, ...]] = {
    "crowded_1": ("a8237d32fdc6db4f", "c714acfe36621928"),
    "crowded_3": ("4187283a27082d59", "3376f3b794a98349"),
    "forbid_corners": ("64a0f69b5f1dae2f", "f6e2ccafa79f563a"),
    "forecast": ("aa337c5d8a74c193", "59f6e0ffb5d19977"),
    "four_connected": ("4cd5a030eb7eac23", "d49c1b0fa6967870"),
    "lifelong": ("54a22c481762c26a", "bca38b0f3f0ca956"),
    "long_trails": ("8ccf4df990aa8567", "161bdbeb9ed564de"),
    "maze": ("ad93fa0d695aac51", "13c40099a6923aaa"),
    "no_trails": ("f2282dfc105334f7", "db12b8a3266d65be"),
    "pibt": ("4b4d91e2647caddb", "0a41f775046f1fff"),
    "quick_start": ("459122a56c32f239", "7c92487adabea437"),
    "reference_obs": ("bb2e3f2ccf5ff65e", "eb45f1c065cf7eed"),
    "vanish": ("9da4e10efcf1f7e1", "85335307024c08da"),
    "yield": ("ff3802400457921d", "4d1eb5d1ff00a7a5"),
}


# crowded III (175 agents, about 7 s on a busy 2-core machine) runs with the full suite only.
@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=pytest.mark.slow) if c == "crowded_3" else c for c in sorted(CASES)],
)
def test_episodes_match_the_recorded_digests(case):
    got = tuple(episode_digest(CASES[case], seed) for seed in SEEDS)
    assert got == GOLDEN[case], (
        f"{case}: the episodes differ from the recorded ones; if main's own code fails here on a "
        "new machine, regenerate GOLDEN from main first (module docstring)"
    )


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
