"""The arithmetic precisions a learned actor can evaluate in (torch-free, for the CLI's checks).

`fp32` is the module's own arithmetic and actions. `bf16` runs the first layer of the actor's
observation encoder in bfloat16 (`policies.actor_pass`): faster on CPUs with AMX or AVX-512
BF16, but its logits round differently, so its actions are not the fp32 ones (docs/results.md measures how much).
"""

from __future__ import annotations

from rllib_abmapper.env.config import ConfigError

__all__ = ["PRECISIONS", "check_precision"]

#: Allowed values of `CheckpointPolicy(precision=)` and `abmapper evaluate --precision`.
PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str) -> str:
    """`precision` if it is one of `PRECISIONS`.

    Raises:
        ConfigError: another value; the message names `--precision` and the allowed values.
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"--precision: {precision!r}; allowed: {', '.join(PRECISIONS)}")
    return precision
