"""Mapper (independent per-agent A2C with evolution) and the two ablations of the paper.

Importing it registers `Mapper`, `MapperAttention` and `MapperBicNet` with Tune.
"""

from ray.tune.registry import register_trainable

from rllib_abmapper.algorithms.mapper.mapper import (
    Mapper,
    MapperAttention,
    MapperAttentionConfig,
    MapperBicNet,
    MapperBicNetConfig,
    MapperConfig,
)

__all__ = [
    "Mapper",
    "MapperAttention",
    "MapperAttentionConfig",
    "MapperBicNet",
    "MapperBicNetConfig",
    "MapperConfig",
]

for _algorithm in (Mapper, MapperAttention, MapperBicNet):
    register_trainable(_algorithm.__name__, _algorithm)
