"""Golden episodes of `TeamMAPFEnv` with `episode_sampling`: its padded observations, rewards and
infos reproduce, bit for bit, what the env returned before the sampled path was sped up.

Each case plays a few seeded episodes with random team actions (padding rows included) and hashes,
at the reset and at every step, every observation and info array (values, shape, dtype, in key
order), the team reward, the done flags and the drawn team size. The expected digests were computed
from the code before the change (the main checkout at commit 30113cc, issue 17) with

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
        digest.update(np.ascontiguousarray(part).tobytes())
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
    "sizes": "9d9aab603e2e72ece8f9f2035c0247f9ef5db4296c8d707e760ffd3de0026537",
    "sizes_and_families": "7aff1c2f49fd6f1f9a973ab17f8521734bfed8cda172e63a301be21f07b58722",
    "expert_labels": "d4af44112a96fadf8028e0294223aa9625d2360e484a90d4ee5222731bc68b8b",
    "reference_obs": "e7189300c19ed0e907eab0a8e5498913e60b94aaf623022c548eecc37c27fd83",
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_sampled_episodes_match_the_recorded_ones(name):
    assert case_digest(name) == GOLDEN[name]


if __name__ == "__main__":
    for case in CASES:
        print(f'    "{case}": "{case_digest(case)}",')
