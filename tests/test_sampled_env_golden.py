"""Golden episodes of `TeamMAPFEnv` with `episode_sampling`: its padded observations, rewards and
infos reproduce, bit for bit, what the env returned before the sampled path was sped up.

Each case plays a few seeded episodes with random team actions (padding rows included) and hashes,
at the reset and at every step, every observation and info array (values, shape, dtype, in key
order), the team reward, the done flags and the drawn team size, floats rounded to `DECIMALS`. The
expected digests were first computed from the code before the change (commit 30113cc, issue 17),
then again, with the rounding, from main at 949a8e1 on another machine (2026-12-21; see
tests/env/test_step_golden.py), with

    PYTHONPATH=/work/main python tests/test_sampled_env_golden.py

which prints the `GOLDEN` table below. A change that is meant to alter episodes must say so and
regenerate the table.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest

from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.team_form import TEAM_ID

EPISODES = 4
#: Decimals floats are rounded to before hashing (last-bit float noise does not count).
DECIMALS = 9
MAX_STEPS = 60

CASES: dict[str, dict[str, Any]] = {
    "sizes": {
        "scenario": "crowded_1",
        "episode_sampling": {"num_agents": {"range": [20, 50]}},
    },
    "sizes_and_families": {
        "scenario": "crowded_1",
        "episode_sampling": {
            "num_agents": [10, 25, 40],
            "map_generator": ["warehouse", "maze", "rooms"],
            "map_seed": {"range": [0, 3]},
            "num_dynamic_obstacles": {"range": [5, 30]},
        },
    },
    "expert_labels": {
        "scenario": "crowded_1",
        "expert_actions": True,
        "agent_conflicts": "yield",
        "episode_sampling": {"num_agents": [12, 30], "obstacle_agitation": [0.0, 2.0]},
    },
    "reference_obs": {
        "scenario": "tiny",
        "observation": "reference",
        "episode_sampling": {"num_agents": {"range": [1, 6]}, "map_seed": [0, 1]},
    },
}


def _update(digest: Any, part: Any) -> None:
    """Hashes nested dicts of arrays and scalars, keys in sorted order."""
    if isinstance(part, dict):
        for key in sorted(part):
            digest.update(str(key).encode())
            _update(digest, part[key])
    elif isinstance(part, np.ndarray):
        digest.update(f"{part.shape}{part.dtype}".encode())
        if part.dtype.kind == "f":
            # Reductions' last bit depends on the CPU's vector width: hash what is portable.
            part = np.round(part.astype(np.float64), DECIMALS)
        digest.update(np.ascontiguousarray(part).tobytes())
    elif isinstance(part, float):
        digest.update(repr(round(part, DECIMALS)).encode())
    else:
        digest.update(repr(part).encode())


def case_digest(name: str) -> str:
    """The digest of `EPISODES` seeded episodes of case `name`."""
    env = TeamMAPFEnv({**CASES[name], "seed": 5})
    rng = np.random.default_rng(17)
    digest = hashlib.sha256()
    for episode in range(EPISODES):
        # A seeded reset, then one unseeded one: both draw streams are covered.
        _update(digest, env.reset(seed=100 + episode if episode % 2 == 0 else None))
        for _ in range(MAX_STEPS):
            actions = rng.integers(0, env.world.num_actions, env.team_size)
            out = env.step({TEAM_ID: actions})
            _update(digest, out)
            if out[2]["__all__"] or out[3]["__all__"]:
                break
    return digest.hexdigest()


GOLDEN: dict[str, str] = {
    "sizes": "c4ab216151ec2a9afd7b6fc887924e408f101bc01071dab41a68798906068c51",
    "sizes_and_families": "22f4d0f3c610b4dca0afcd209dc36474f7e685ea9154512e057c83c352b20913",
    "expert_labels": "76726f5195cda13df2c5ba0d7d028a3353249492836274a69e505c4c3772b610",
    "reference_obs": "a5cd84177fa8888f472d3676367ef6a5fc630a099eaa5a109053ffb47350505b",
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_sampled_episodes_match_the_recorded_ones(name):
    assert case_digest(name) == GOLDEN[name], (
        f"{name}: the episodes differ from the recorded ones; if main's own code fails here on a "
        "new machine, regenerate GOLDEN from main first (module docstring)"
    )


if __name__ == "__main__":
    for case in CASES:
        print(f'    "{case}": "{case_digest(case)}",')
