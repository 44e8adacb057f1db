"""rllib_abmapper: AB-Mapper and Mapper for Ray RLlib.

Importing the package registers its environments with Tune (`abmapper_team`,
`abmapper_per_agent`), so `config.environment("abmapper_team")` works right after
`import rllib_abmapper`. The RLlib front-ends themselves are imported on first use.
"""

from typing import Any

from rllib_abmapper.env.config import EnvConfig, make_env_config
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.registration import ENV_NAMES, register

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


register()
