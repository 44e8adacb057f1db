"""Registration of the environments with Tune, so an `env:` string in a YAML resolves.

RLlib's new-stack EnvRunners resolve an env string only through Tune's registry or gymnasium, never
as a class path. The creators import the RLlib front-ends lazily, so registering costs only Tune's
registry import, and `import rllib_abmapper.env...` stays light.
"""

from __future__ import annotations

from typing import Any

#: Tune registry names of the two front-ends (`config.environment("abmapper_team", ...)`).
ENV_NAMES = {"team": "abmapper_team", "per_agent": "abmapper_per_agent"}


def make_team_env(config: Any = None) -> Any:
    """Creator of `abmapper_team` (module-level, so cloudpickle stores it by reference)."""
    from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

    return TeamMAPFEnv(config)


def make_per_agent_env(config: Any = None) -> Any:
    """Creator of `abmapper_per_agent`."""
    from rllib_abmapper.multi_agent_envs import PerAgentMAPFEnv

    return PerAgentMAPFEnv(config)


def register() -> None:
    """Registers both front-ends with Tune under `ENV_NAMES` (safe to call again).

    Before `ray.init()` the names wait in the driver and are pushed to the cluster when it starts;
    that push happens once, so after `ray.shutdown()` and a new `ray.init()` in the same process,
    call `register()` again.
    """
    from ray.tune.registry import register_env

    register_env(ENV_NAMES["team"], make_team_env)
    register_env(ENV_NAMES["per_agent"], make_per_agent_env)
