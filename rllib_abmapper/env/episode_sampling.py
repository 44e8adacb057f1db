"""Env settings drawn per episode: `env_config.episode_sampling`, lists and integer ranges.

One training run can cover several team sizes, obstacle counts, map families, map seeds and map
files: each listed field takes, at every episode, one value drawn from a generator seeded by the
env's `seed`, so a seeded env replays the same sequence of episodes. The spec is data only::

    episode_sampling:
      num_agents: [20, 35, 50]              # a non-empty list: one of its values
      num_dynamic_obstacles: {range: [10, 30]}  # an integer range, both ends included
      map_generator: [warehouse, maze, rooms]
      map_seed: {range: [0, 9]}

Only settings that leave the observation and action spaces' per-agent shapes alone can be drawn
(`SAMPLED_FIELDS`); the team front-end pads the team to the largest drawn size
(`EpisodeSampler.max_agents`). One `GridWorld` per distinct drawn setting is kept, at most
`CACHE_SIZE`, least recently used first out; worlds on the same map share its distance tables
(`distance_fields.shared_oracle`).

numpy only, as the rest of the env core.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rllib_abmapper.env.config import ConfigError, EnvConfig, make_env_config
from rllib_abmapper.env.distance_fields import reserve_shared_oracles
from rllib_abmapper.env.grid_world import GridWorld

#: The env_config key of the spec.
SAMPLING_KEY = "episode_sampling"

#: Fields that define a map: one world (and one set of distance tables) per distinct setting.
MAP_FIELDS = (
    "map_file",
    "map_generator",
    "map_height",
    "map_width",
    "obstacle_density",
    "maze_loop_fraction",
    "room_size",
    "doors_per_wall",
    "map_seed",
)
#: Every field a spec may draw: the map, the team, the obstacles and the tasks. Observation,
#: move-rule and front-end fields stay fixed: they set the spaces' per-agent shapes or the rules.
SAMPLED_FIELDS = (
    "num_agents",
    "num_dynamic_obstacles",
    *MAP_FIELDS,
    "blind_obstacle_fraction",
    "obstacle_patience",
    "obstacle_agitation",
    "goal_range",
    "budget_factor",
    "start_placement",
    "centre_fraction",
)
#: Distinct drawn settings whose worlds one env keeps: each holds its per-agent arrays and
#: takes about 1.5 ms to build once its map's distance tables exist (measured on crowded I
#: maps); the tables, 40-75 ms a map, are shared per map by the process
#: (`distance_fields.reserve_shared_oracles`, up to 64 maps).
CACHE_SIZE = 32
#: Distinct maps the pre-training check builds at most; wider specs are checked on a seeded
#: sample of this many (plus the first), each with the largest team and obstacle count.
CHECK_LIMIT = 64
#: Sub-stream of the env seed for the draws, apart from the world's own streams.
_STREAM = 0x5A3


@dataclass(frozen=True)
class _Choice:
    """One field's candidates: a tuple of values, or the integers `lo..hi`."""

    values: tuple[Any, ...] | None
    lo: int = 0
    hi: int = 0

    def draw(self, rng: np.random.Generator) -> Any:
        if self.values is None:
            return int(rng.integers(self.lo, self.hi + 1))
        return self.values[int(rng.integers(len(self.values)))]

    def all_values(self) -> list[Any]:
        return list(self.values) if self.values is not None else list(range(self.lo, self.hi + 1))

    @property
    def size(self) -> int:
        return len(self.values) if self.values is not None else self.hi - self.lo + 1

    def largest(self) -> Any:
        return max(self.values) if self.values is not None else self.hi


def _where(name: Any) -> str:
    return f"env_config.{SAMPLING_KEY}.{name}"


def _parse_choice(name: str, spec: Any) -> _Choice:
    where = _where(name)
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: empty list; give at least one value")
        bad = [v for v in spec if isinstance(v, (list, dict)) or v is None]
        if bad:
            raise ConfigError(f"{where}: list values must be single settings, got {bad[0]!r}")
        return _Choice(tuple(spec))
    if isinstance(spec, Mapping) and set(spec) == {"range"}:
        ends = spec["range"]
        ok = (
            isinstance(ends, list)
            and len(ends) == 2
            and all(isinstance(e, int) and not isinstance(e, bool) for e in ends)
        )
        if not ok:
            raise ConfigError(f"{where}.range: expected [low, high], two integers; got {ends!r}")
        lo, hi = ends
        if lo > hi:
            raise ConfigError(f"{where}.range: low {lo} is above high {hi}; expected low <= high")
        if EnvConfig.model_fields[name].annotation not in (int, int | None):
            raise ConfigError(
                f"{where}.range: {name} is not an integer setting; give a list of values"
            )
        return _Choice(None, lo, hi)
    raise ConfigError(f"{where}: expected a list of values or {{range: [low, high]}}; got {spec!r}")


def _refused(base: Mapping[str, Any], name: str, values: list[Any]) -> tuple[Any, str] | None:
    """The first of `values` the field `name` refuses over `base`, and why; None if none."""
    for value in values:
        try:
            make_env_config({**base, name: value})
        except ConfigError as err:  # noqa: PERF203 -- a refusal ends the loop
            return value, str(err).removeprefix("invalid environment config: ")
    return None


class EpisodeSampler:
    """Draws each episode's settings and keeps one world per distinct setting.

    Args:
        config: an env_config holding `episode_sampling`; the other keys are the base every
            draw overrides.

    Raises:
        ConfigError: an unknown field, an empty list, a bad range, or a value the field refuses,
            naming `env_config.episode_sampling.<field>`.
    """

    def __init__(self, config: Mapping[str, Any]):
        spec = config.get(SAMPLING_KEY)
        if not isinstance(spec, Mapping) or not spec:
            raise ConfigError(
                f"env_config.{SAMPLING_KEY}: expected a non-empty mapping of field: list or "
                f"{{range: [low, high]}}; got {spec!r}"
            )
        self.base = {k: v for k, v in config.items() if k != SAMPLING_KEY}
        base_cfg = make_env_config(self.base)
        choices: dict[str, _Choice] = {}
        for name in sorted(spec, key=str):  # sorted: the draw order does not hang on key order
            if name not in SAMPLED_FIELDS:
                raise ConfigError(
                    f"{_where(name)}: not a field episodes can draw; allowed: "
                    f"{', '.join(SAMPLED_FIELDS)}"
                )
            choice = _parse_choice(name, spec[name])
            values = choice.all_values() if choice.values is not None else [choice.lo, choice.hi]
            # Every range constraint of these fields is monotone: checking the ends does.
            refused = _refused(self.base, name, values)
            if refused is not None:
                raise ConfigError(f"{_where(name)}: value {refused[0]!r} refused: {refused[1]}")
            choices[name] = choice
        self.choices = choices
        #: The padded team size: the largest team any episode draws.
        self.max_agents = (
            int(choices["num_agents"].largest()) if "num_agents" in choices else base_cfg.num_agents
        )
        maps = int(np.prod([choices[n].size for n in MAP_FIELDS if n in choices]))
        reserve_shared_oracles(maps)
        seed = base_cfg.seed
        self.rng = np.random.default_rng(None if seed is None else [seed, _STREAM])
        self._worlds: OrderedDict[tuple[tuple[str, Any], ...], GridWorld] = OrderedDict()
        # Settings built once (tasks checked then): a world evicted and built again skips the
        # check, which is deterministic in the setting.
        self._checked: set[tuple[tuple[str, Any], ...]] = set()

    def largest_setting(self) -> dict[str, Any]:
        """The first candidate of every field, with the largest team and obstacle count."""
        out = {name: c.all_values()[0] if c.values else c.lo for name, c in self.choices.items()}
        for name in ("num_agents", "num_dynamic_obstacles"):
            if name in self.choices:
                out[name] = self.choices[name].largest()
        return out

    def world(self, setting: Mapping[str, Any]) -> GridWorld:
        """The cached world of a drawn setting (built on first use)."""
        key = tuple(sorted(setting.items()))
        world = self._worlds.get(key)
        if world is None:
            if len(self._worlds) >= CACHE_SIZE:
                self._worlds.popitem(last=False)
            world = self._worlds[key] = _build(
                self.base, setting, check_tasks=key not in self._checked
            )
            self._checked.add(key)
        else:
            self._worlds.move_to_end(key)
        return world

    def next_episode(self, seed: int | None = None) -> tuple[GridWorld, int, dict[str, Any]]:
        """Draws the next episode.

        Args:
            seed: re-seeds the draws (same seed, same episode), as `reset(seed=...)` does.

        Returns:
            `(world, episode_seed, setting)`: reset `world` with `episode_seed`.
        """
        if seed is not None:
            self.rng = np.random.default_rng([seed, _STREAM])
        setting = {name: c.draw(self.rng) for name, c in self.choices.items()}
        episode_seed = int(self.rng.integers(2**63 - 1))
        return self.world(setting), episode_seed, setting

    def check_settings(self) -> list[dict[str, Any]]:
        """The settings a pre-training check builds, one per distinct map.

        Each distinct map (a seeded sample of `CHECK_LIMIT` when there are more) with the largest
        team and obstacle count, the other fields at their first value.
        """
        fixed = self.largest_setting()
        map_names = [n for n in MAP_FIELDS if n in self.choices]
        sizes = [self.choices[n].size for n in map_names]
        total = int(np.prod(sizes)) if sizes else 1
        if total <= CHECK_LIMIT:
            combos = list(itertools.product(*(self.choices[n].all_values() for n in map_names)))
        else:
            rng = np.random.default_rng(0)
            picks = {0, *(int(i) for i in rng.integers(total, size=CHECK_LIMIT - 1))}
            combos = []
            for flat in sorted(picks):
                combo = []
                for n, size in zip(reversed(map_names), reversed(sizes), strict=True):
                    flat, i = divmod(flat, size)
                    c = self.choices[n]
                    combo.append(c.values[i] if c.values is not None else c.lo + i)
                combos.append(tuple(reversed(combo)))
        return [{**fixed, **dict(zip(map_names, combo, strict=True))} for combo in combos]


def refuse_sampling(config: Mapping[str, Any] | EnvConfig, where: str, what: str, how: str) -> None:
    """Raises a one-line ConfigError when `config` draws settings per episode.

    Evaluations, renders and bounds play one fixed setting (`GridWorld`): a spec there would be
    ignored, and the numbers would silently be those of the base setting only.

    Args:
        config: an env_config or `EnvConfig`.
        where: how the user names the key (`--set episode_sampling`, `final_evaluation.set`).
        what: what plays the fixed setting (`abmapper evaluate`).
        how: how to give one setting instead.
    """
    spec = config.episode_sampling if isinstance(config, EnvConfig) else config.get(SAMPLING_KEY)
    if spec is None:
        return
    raise ConfigError(
        f"{where}: {what} plays one fixed setting and would ignore the settings drawn per "
        f"episode; evaluate one team size and map family at a time, {how}"
    )


def check_episode_sampling(config: Mapping[str, Any]) -> None:
    """Builds a world for every setting of `EpisodeSampler.check_settings`; no-op without a spec.

    Raises:
        ConfigError: the spec is malformed, or a drawn setting gives an impossible world (a
            missing map, more agents than free cells), naming the field and the setting.
    """
    if config.get(SAMPLING_KEY) is None:
        return
    sampler = EpisodeSampler(config)
    for setting in sampler.check_settings():
        _build(sampler.base, setting)


def _build(
    base: Mapping[str, Any], setting: Mapping[str, Any], check_tasks: bool = True
) -> GridWorld:
    """The world of one drawn setting; its ConfigError names the setting."""
    try:
        return GridWorld({**base, **setting}, check_tasks=check_tasks)
    except ConfigError as err:
        detail = str(err).removeprefix("invalid environment config: ")
        drawn = ", ".join(f"{k}={v!r}" for k, v in setting.items())
        raise ConfigError(
            f"env_config.{SAMPLING_KEY}: the drawn setting {drawn} fails: {detail}"
        ) from None
