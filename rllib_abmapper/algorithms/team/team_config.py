"""What the configs of every team algorithm share: the team policy, its defaults, the lr check.

`ABMapperConfig` and `MapperConfig` (and so the ablations built on them) train on the team env
(`abmapper_team`) with the single policy `TEAM_POLICY`, every agent id mapped to it, and the
metrics callback; `set_team_defaults` sets those in their `__init__`.
"""

from __future__ import annotations

import itertools
from typing import Any

from rllib_abmapper.names import ENV_NAMES
from rllib_abmapper.team_form import TEAM_ID

__all__ = ["TEAM_POLICY", "is_lr_or_schedule", "map_to_team", "set_team_defaults"]

#: The single RLlib agent and policy of the team env.
TEAM_POLICY = TEAM_ID


def map_to_team(agent_id: Any, *args: Any, **kwargs: Any) -> str:
    """Policy mapping: every agent id of the team env runs the team policy."""
    return TEAM_POLICY


def set_team_defaults(config: Any) -> None:
    """Sets the team env, the single team policy and its mapping, and the metrics callback.

    Args:
        config: an `AlgorithmConfig` being built (its `__init__`).
    """
    # Imported here: the import hook (`auto_register`) may load this module while the callbacks
    # module is itself still importing ray.rllib.
    from rllib_abmapper.callbacks import MAPFMetricsCallback

    config.env = ENV_NAMES["team"]
    config.multi_agent(policies={TEAM_POLICY}, policy_mapping_fn=map_to_team)
    config.callbacks_class = MAPFMetricsCallback


def is_lr_or_schedule(value: Any, allow_zero: bool = False) -> bool:
    """A positive number, or `[[0, lr], [t1, lr1], ...]` with ascending steps, all lrs > 0.

    With `allow_zero`, 0 is allowed too (a coefficient switched off, or annealed to 0).

    Example:
        >>> is_lr_or_schedule(1e-4), is_lr_or_schedule([[0, 1e-3], [1000, 1e-4]])
        (True, True)
        >>> is_lr_or_schedule(0.0), is_lr_or_schedule(0.0, allow_zero=True)
        (False, True)
    """

    def positive(x: Any) -> bool:
        number = isinstance(x, int | float) and not isinstance(x, bool)
        return number and (x >= 0 if allow_zero else x > 0)

    if positive(value):
        return True
    if not isinstance(value, list | tuple) or not value:
        return False
    if not all(isinstance(p, list | tuple) and len(p) == 2 for p in value):
        return False
    steps = [p[0] for p in value]
    return (
        steps[0] == 0
        and all(isinstance(t, int) and not isinstance(t, bool) for t in steps)
        and all(a < b for a, b in itertools.pairwise(steps))
        and all(positive(p[1]) for p in value)
    )
