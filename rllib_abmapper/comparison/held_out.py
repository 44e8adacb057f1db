"""The comparison's held-out evaluation: maps no run trained on, the same episodes for every row.

Every final policy of a sweep, and the classical rows (LRA*, LRA* with yielding), play
`episodes` episodes (world seeds `seed, seed + 1, ...`) on each generated map of `map_seeds`,
once per action mode of `actions` (`greedy`: the most likely action; `sampled`: drawn from the
policy). The world is the run's training world with `map_seed` replaced and the keys that only
change rewards or training (`final_evaluation.TRAINING_ONLY`) removed, as `final_evaluation:`
does, so a row of the table is rerun by `abmapper evaluate ... --set map_seed=M --seed SEED`.
Per-episode success rates are kept, so any two rows can be differenced over the same episodes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.env.config import ConfigError, make_env_config

#: Action modes of a learned policy at evaluation.
ACTIONS = ("greedy", "sampled")

#: Classical rows of the table: name -> label (the policies of `abmapper evaluate --policy`).
CLASSICAL: dict[str, str] = {"lra_star_no_yield": "LRA*", "lra_star": "LRA* + yield"}


@dataclass(frozen=True)
class HeldOut:
    """The held-out episodes every row of a comparison plays.

    Attributes:
        map_seeds: generated maps, none of them a training map.
        episodes: episodes per map.
        seed: episode `k` of each map is the world reset with seed `seed + k`.
        actions: the learned policies' action modes, a subset of `ACTIONS`.
    """

    map_seeds: tuple[int, ...] = (100, 101, 102, 103, 104)
    episodes: int = 100
    seed: int = 50_000
    actions: tuple[str, ...] = ACTIONS

    def check(self) -> None:
        """ConfigError naming the flag when a value is out of range."""
        if not self.map_seeds or len(set(self.map_seeds)) != len(self.map_seeds):
            raise ConfigError(
                f"--eval-map-seeds: give distinct integers >= 0, got {list(self.map_seeds)}"
            )
        if any(s < 0 for s in self.map_seeds):
            raise ConfigError(f"--eval-map-seeds: integers >= 0, got {list(self.map_seeds)}")
        if self.episodes < 1:
            raise ConfigError(f"--eval-episodes: episodes per map, >= 1; got {self.episodes}")
        if self.seed < 0:
            raise ConfigError(f"--eval-seed: >= 0, got {self.seed}")
        bad = [a for a in self.actions if a not in ACTIONS]
        if bad or not self.actions or len(set(self.actions)) != len(self.actions):
            raise ConfigError(
                f"--eval-actions: {list(self.actions)}; allowed: one or both of "
                f"{', '.join(ACTIONS)}"
            )

    def as_dict(self) -> dict[str, Any]:
        """Plain data for result files (what a rerun must match to reuse a result)."""
        return {
            "map_seeds": list(self.map_seeds),
            "episodes": self.episodes,
            "seed": self.seed,
        }


def evaluation_world(env_config: Mapping[str, Any], map_seed: int) -> dict[str, Any]:
    """The training world on map `map_seed`, without the keys that change training only."""
    from rllib_abmapper.final_evaluation import TRAINING_ONLY

    world = {k: v for k, v in env_config.items() if k not in TRAINING_ONLY}
    return {**world, "map_seed": map_seed}


def check_world(env_config: Mapping[str, Any], held_out: HeldOut, where: str) -> None:
    """ConfigError when the held-out maps cannot be played in this world (before Ray starts)."""
    train = make_env_config(dict(env_config))
    if train.map_file is not None or train.map_ascii is not None:
        raise ConfigError(
            f"{where}: --eval-map-seeds pick generated maps, but this env reads its map from a "
            "file or ascii; compare envs with generated maps"
        )
    if train.map_seed in held_out.map_seeds:
        raise ConfigError(
            f"--eval-map-seeds: {train.map_seed} is the map {where} trains on; held-out maps "
            "must differ from it"
        )
    for map_seed in held_out.map_seeds:
        make_env_config(evaluation_world(env_config, map_seed))


def play(
    make_policy: Callable[[], Any], env_config: Mapping[str, Any], held_out: HeldOut
) -> dict[str, Any]:
    """Plays the held-out episodes with a fresh policy per map (seeded as `evaluate --seed`).

    Returns:
        `success_rate`, `success_ci95` (95% interval over all episodes), `collision_rate`,
        `extra_time`, `success_per_map`, `episode_success` (per episode, maps in order),
        `agent_steps` and `seconds`.
    """
    from rllib_abmapper.evaluation import evaluate, mean_ci95

    success: list[float] = []
    collisions: list[float] = []
    extra: list[float] = []
    per_map: list[float] = []
    agent_steps, seconds = 0, 0.0
    for map_seed in held_out.map_seeds:
        report = evaluate(
            evaluation_world(env_config, map_seed), make_policy(), held_out.episodes, held_out.seed
        )
        rates = [e["success_rate"] for e in report.episodes]
        success += rates
        collisions += [e["collision_rate"] for e in report.episodes]
        extra += [e["extra_time"] for e in report.episodes]
        per_map.append(float(np.mean(rates)))
        agent_steps += report.agent_steps
        seconds += report.seconds
    rate, ci = mean_ci95(success)
    return {
        "success_rate": rate,
        "success_ci95": ci,
        "collision_rate": float(np.nanmean(collisions)),
        "extra_time": float(np.nanmean(extra)),
        "success_per_map": per_map,
        "episode_success": success,
        "agent_steps": agent_steps,
        "seconds": seconds,
    }


def paired_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Mean and 95% interval of the per-episode difference `a - b` (same episodes, in order)."""
    from rllib_abmapper.evaluation import mean_ci95

    return mean_ci95(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def classical_policy(name: str, seed: int) -> Any:
    """The `CLASSICAL` policy `name`, as `abmapper evaluate --policy NAME --seed SEED` builds it."""
    from rllib_abmapper.policies.lra_star import LRAStarPolicy

    if name not in CLASSICAL:
        raise ConfigError(f"classical policy {name!r}; allowed: {', '.join(CLASSICAL)}")
    return LRAStarPolicy(yield_to_priority=name == "lra_star", seed=seed)


def classical_rows(
    env: str, env_config: Mapping[str, Any], held_out: HeldOut, out: Path
) -> dict[str, dict[str, Any]]:
    """Each `CLASSICAL` policy on the held-out episodes of `env`, cached in `out/classical/`.

    A cached file made with other held-out settings or another world is played again.
    """
    path = out / "classical" / f"{env}.json"
    key = {"held_out": held_out.as_dict(), "env_config": json.loads(json.dumps(env_config))}
    try:
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["rows"]
    except (OSError, json.JSONDecodeError, AttributeError):
        pass
    rows = {
        name: play(lambda name=name: classical_policy(name, held_out.seed), env_config, held_out)
        for name in CLASSICAL
    }
    write_json_atomic(path, {"key": key, "rows": rows})
    return rows


def write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """Writes `data` as JSON so that the file is complete or absent (temp file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
    os.replace(tmp, path)
