"""Registration with Tune: the environments (`env:` strings) and the algorithms (`run:` names).

RLlib's new-stack EnvRunners resolve an env string only through Tune's registry or gymnasium, never
as a class path. The env creators import the RLlib front-ends lazily; the algorithm classes must be
registered themselves, which imports RLlib's PPO (about a second). When this happens without a
call: `auto_register`. The names themselves: `names`.
"""

from __future__ import annotations

from typing import Any

from rllib_abmapper.names import ALGORITHM_NAMES, ENV_NAMES

__all__ = [
    "ALGORITHM_NAMES",
    "ENV_NAMES",
    "make_per_agent_env",
    "make_team_env",
    "register",
    "register_algorithms",
    "register_envs",
]


def make_team_env(config: Any = None) -> Any:
    """Creator of `abmapper_team` (module-level, so cloudpickle stores it by reference)."""
    from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

    return TeamMAPFEnv(config)


def make_per_agent_env(config: Any = None) -> Any:
    """Creator of `abmapper_per_agent`."""
    from rllib_abmapper.multi_agent_envs import PerAgentMAPFEnv

    return PerAgentMAPFEnv(config)


def register_envs() -> None:
    """Registers the envs (`ENV_NAMES`) with Tune (idempotent); imports only Tune's registry."""
    from ray.tune.registry import register_env

    register_env(ENV_NAMES["team"], make_team_env)
    register_env(ENV_NAMES["per_agent"], make_per_agent_env)


def register_algorithms() -> None:
    """Registers the algorithms (`ALGORITHM_NAMES`) with Tune (idempotent); imports RLlib's PPO."""
    from ray.tune.registry import register_trainable

    from rllib_abmapper.algorithms.abmapper import ABMapper
    from rllib_abmapper.algorithms.mapper import Mapper, MapperAttention, MapperBicNet

    for algorithm in (ABMapper, Mapper, MapperAttention, MapperBicNet):
        register_trainable(algorithm.__name__, algorithm)


def register() -> None:
    """Registers the envs (`ENV_NAMES`) and algorithms (`ALGORITHM_NAMES`) with Tune (idempotent).

    `import rllib_abmapper` does this once RLlib is imported (`auto_register`). Before
    `ray.init()` the names wait in the driver and are pushed to the cluster when it starts; that
    push happens once, so after `ray.shutdown()` and a new `ray.init()` in the same process, call
    `register()` again.
    """
    register_envs()
    register_algorithms()
