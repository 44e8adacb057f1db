"""rllib_abmapper: AB-Mapper and Mapper for Ray RLlib.

Importing the package registers its environments (`abmapper_team`, `abmapper_per_agent`) and
algorithms (`ABMapper`, `Mapper`, ...) with Tune as soon as `ray.rllib` is imported, before or
after this package (`auto_register`), so `config.environment("abmapper_team")` and
`Tuner("ABMapper")` work after `import rllib_abmapper`. Importing the package itself, the env core
(`rllib_abmapper.env`) or an exported actor imports neither Ray nor torch. The RLlib front-ends are
imported on first use.
"""

from typing import Any

from rllib_abmapper.auto_register import register_when_rllib_loads
from rllib_abmapper.env.config import EnvConfig, make_env_config
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.names import ENV_NAMES
from rllib_abmapper.registration import register

__version__ = "0.1.0"

__all__ = [
    "ENV_NAMES",
    "EnvConfig",
    "GridWorld",
    "PerAgentMAPFEnv",
    "TeamMAPFEnv",
    "__version__",
    "make_env_config",
    "register",
]

_LAZY = {"PerAgentMAPFEnv", "TeamMAPFEnv"}


def __getattr__(name: str) -> Any:
    # The front-ends import ray.rllib (seconds); load them only when asked for.
    if name in _LAZY:
        from rllib_abmapper import multi_agent_envs

        return getattr(multi_agent_envs, name)
    raise AttributeError(f"module 'rllib_abmapper' has no attribute {name!r}")


register_when_rllib_loads()
